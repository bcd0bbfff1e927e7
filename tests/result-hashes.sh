#!/usr/bin/env bash
# SHA-256 of every CSV that the README's main job and each study write, one
# line per file (path relative to the output folder), sorted: the proof that
# a refactoring keeps every result bit-identical. Run it before and after a
# change and diff the two listings:
#
#   bash tests/result-hashes.sh > before.txt   # on the old commit
#   bash tests/result-hashes.sh > after.txt    # on the new one
#   diff before.txt after.txt
#
# Uses target/release/tkr (built first unless TKR_BIN names a binary); the
# studies run at coarse steps (the same on both sides), about 3 minutes on
# two cores. TKR_HASH_OUT keeps the outputs (default: a temporary folder).
set -euo pipefail
cd "$(dirname "$0")/.."

if [ -z "${TKR_BIN:-}" ]; then
  cargo build --release --quiet --bin tkr
  TKR_BIN="$PWD/target/release/tkr"
fi
out="${TKR_HASH_OUT:-$(mktemp -d)}"
mkdir -p "$out"

run() {
  local name="$1"
  shift
  if ! "$TKR_BIN" "$@" --out "$out/$name" >"$out/$name.log" 2>&1; then
    echo "error: '$name' failed (tkr $*); its log: $out/$name.log" >&2
    tail -5 "$out/$name.log" >&2
    exit 1
  fi
}

run main run ap-drawer
run ie-rotation run ie-rotation
run drawer-dynamic run ap-drawer --solver trbdf2 --cycles 1
run drawer-lua run lua/ap_drawer.lua
run astm run lua/astm_f1223.lua
run contact contact
run secondary-dof study secondary-dof --cycles 1
run pcl study pcl --quick --threads 2
run squat rig squat
run patellar-height study patellar-height --step 9 --threads 2
run micromotion study micromotion --step 9 --threads 2

(cd "$out" && find . -name '*.csv' -print0 | sort -z | xargs -0 sha256sum)
