#!/usr/bin/env bash
# Mutation run over protocol/ and the slave model (firmware_sim/slave.py, slave_fast.py, slave_defs.py) with mutmut (docs/testing.md).
#
#   .venv/bin/pip install -e '.[test,mutation]'
#   timeout 3600 tools/mutation.sh            # about 15-20 min on 2 shared cores; prints the survivor count
#
# The run works on a copy of the working tree (tracked and new files, as they are now) in $MUTATION_WORK (default
# /tmp/legnet-mutation), so the checkout is never mutated and you can keep working. mutmut's settings are in
# pyproject.toml [tool.mutmut] (what is mutated, which tests run). Results: $MUTATION_WORK/summary.txt (counts, and
# every survivor with its diff), `cd $MUTATION_WORK && mutmut show NAME` for one mutant. Exit status 0 when the run
# completed, whatever survived: it is a measurement, not a gate (it takes too long for the test suite).
# MUTATION_EXCLUDE="tests/a.py tests/b.py" leaves those test files out of the selection (what do they add?).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
work=${MUTATION_WORK:-/tmp/legnet-mutation}
children=${MUTATION_CHILDREN:-2}
mutmut="$root/.venv/bin/mutmut"
[ -x "$mutmut" ] || { echo "tools/mutation.sh: mutmut is not installed: .venv/bin/pip install -e '.[test,mutation]'" >&2; exit 2; }
rm -rf "$work"
mkdir -p "$work"
(cd "$root" && git ls-files -co --exclude-standard -z | tar --null -cf - -T -) | tar -xf - -C "$work"
cd "$work"
if [ -n "${MUTATION_EXCLUDE:-}" ]; then
  "$root/.venv/bin/python" - "$MUTATION_EXCLUDE" <<'PY'
import re, sys
text = open("pyproject.toml").read()
for name in sys.argv[1].split():
    text = re.sub(rf'\s*"{re.escape(name)}",?', "", text)
open("pyproject.toml", "w").write(text)
PY
  grep -A3 "pytest_add_cli_args_test_selection" pyproject.toml >&2
fi
echo "mutmut run in $work (log: $work/mutmut-run.log)" >&2
start=$(date +%s)
"$mutmut" run --max-children "$children" >mutmut-run.log 2>&1
"$mutmut" results --all true 2>/dev/null >results.txt
"$root/.venv/bin/python" "$root/tools/mutation_summary.py" results.txt "$(( $(date +%s) - start ))" | tee summary.txt
