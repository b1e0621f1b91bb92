#!/bin/bash
# shipped.sh COMMIT DEST: the checkpoint shipped at COMMIT (jaxpix/assets/synth-default, sealed
# with its checksums) extracted from git history into DEST; the rows trained from a model that
# is no longer shipped start there. A DEST that holds another checkpoint (say, one retrained
# by the README's recipe) is refused rather than used.
set -e
[ $# -eq 2 ] || { echo "usage: shipped.sh COMMIT DEST" >&2; exit 2; }
cd "$(dirname "$0")/../.."  # the repository root
commit=$1 dest=$2
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
git archive "$commit" jaxpix/assets/synth-default | tar -x --strip-components=3 -C "$tmp"
if [ -d "$dest" ]; then
  diff -rq "$tmp" "$dest" > /dev/null || {
    echo "error: $dest is not the checkpoint shipped at $commit; move it away and run again" >&2
    exit 2
  }
  exit 0
fi
mkdir -p "$(dirname "$dest")"
cp -r "$tmp" "$dest.tmp" && mv "$dest.tmp" "$dest"
