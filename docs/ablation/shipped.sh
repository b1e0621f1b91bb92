#!/bin/bash
# shipped.sh COMMIT DEST: the checkpoint shipped at COMMIT (jaxpix/assets/synth-default, sealed
# with its checksums) extracted from git history into DEST, once; the rows trained from a model
# that is no longer shipped start there.
set -e
cd "$(dirname "$0")/../.."  # the repository root
commit=$1 dest=$2
[ -d "$dest" ] && exit 0
mkdir -p "$dest.tmp"
git archive "$commit" jaxpix/assets/synth-default | tar -x --strip-components=3 -C "$dest.tmp"
mv "$dest.tmp" "$dest"
