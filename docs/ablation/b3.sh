#!/bin/bash
# Row B3, the checkpoint shipped until session 30, as runs/b3-export: the rows trained from it
# (B3b to B3h, B4, B6, C2) start there. It is in git history (67bf447, sealed with its checksums),
# so no copy is kept in the tree; this extracts it once.
set -e
cd "$(dirname "$0")/../.."  # the repository root
[ -d runs/b3-export/4000 ] && exit 0
mkdir -p runs/b3-export.tmp
git archive 67bf447 jaxpix/assets/synth-default | tar -x --strip-components=3 -C runs/b3-export.tmp
mv runs/b3-export.tmp runs/b3-export
