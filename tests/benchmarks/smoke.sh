#!/usr/bin/env bash
# Every benchmark's smoke mode (seconds, tiny sizes, the same code paths), from the repository root:
# a benchmark that no longer runs, or measures nothing, fails here. Each runs even when one before it
# failed; the exit status is 1 if any did. A new script in this folder is run without being listed.
set -uo pipefail
cd "$(dirname "$0")/../.."
failed=()
for script in tests/benchmarks/[!_]*.py; do
    echo "== python $script --smoke"
    started=$SECONDS
    if python "$script" --smoke; then
        echo "-- ok in $((SECONDS - started)) s"
    else
        failed+=("$script")
    fi
done
if ((${#failed[@]})); then
    echo "benchmark smoke runs failed: ${failed[*]}" >&2
    exit 1
fi
