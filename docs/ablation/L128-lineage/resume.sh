#!/bin/bash
# L128 in a fresh checkout: a session that ends inside a stage commits that stage's newest
# checkpoint and the time log under resume/ (runs/ is not in git). This copies each of them
# into runs/l128 where runs/l128 lacks it, then runs train.sh, which resumes the stage.
set -e
shopt -s nullglob  # no resume/ yet: nothing to copy
here=$(cd "$(dirname "$0")" && pwd)
cd "$here/../../.."
mkdir -p runs/l128 runs/abl/eval
[ -e runs/abl/eval/ablation.json ] || cp docs/ablation/ablation.json runs/abl/eval/
for src in "$here"/resume/*; do
  [ -e "runs/l128/$(basename "$src")" ] || cp -r "$src" runs/l128/
done
exec bash "$here/train.sh"
