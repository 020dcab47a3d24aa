#!/usr/bin/env bash
# Install what is missing, then run the test suite: the README's test command and what CI runs.
#
#   bash scripts/test.sh                 # the whole suite, simulator and `slow` tests included
#                                        # (once installed: 14 min on a 2-core Zen 4 EPYC,
#                                        # 5-7 on a 2-core Xeon with AMX at 496 tests)
#   TTP_RL_TEST_FAST=1 bash scripts/test.sh   # skip the tests marked `slow`
#   bash scripts/test.sh tests/hand      # extra pytest arguments are passed through
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
bash scripts/setup.sh
venv="${TTP_RL_VENV:-$root/.venv}"

marker=()
[ "${TTP_RL_TEST_FAST:-0}" = "1" ] && marker=(-m "not slow")
export MUJOCO_GL="${MUJOCO_GL:-egl}"

set +e
"$venv/bin/python" -m pytest "${marker[@]}" "$@"
rc=$?
set -e
# pytest exits 5 when it collected no test: that is a failure of the suite, not a pass.
if [ "$rc" -eq 5 ]; then
  echo "[test] pytest collected no tests: failing" >&2
  exit 1
fi
exit "$rc"
