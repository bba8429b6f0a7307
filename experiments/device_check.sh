#!/usr/bin/env bash
# The GPU check of issue 18, item 6, as one command for a machine with a CUDA device (docs/benchmarks.md,
# "On a GPU machine"): the device's facts, the device tests, the test suite as far as its packages are there,
# and experiments/bench_device.py (the torch engine on the GPU against the compiled kernel on that machine's CPU).
#
#   bash experiments/device_check.sh [--quick]        # logs and JSON under $OUT (default results/device_check)
#
# Runs from a checkout without an install (PYTHONPATH): the machine needs python with torch, numpy, scipy,
# scikit-learn, opencv and pytest; hydra-core, pyserial, rosbags and the other test needs, where missing, can be
# installed first from wheels (PIP_WHEELS=dir: pip install --no-index from that folder). Each step's exit status
# is printed; the script's own is that of the device tests.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-results/device_check}
mkdir -p "$OUT"
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
PY=${PYTHON:-python}
QUICK=()
[ "${1:-}" = "--quick" ] && QUICK=(--quick)
if [ -n "${PIP_WHEELS:-}" ]; then
    $PY -m pip install -q --no-index --no-deps --no-compile --target /tmp/iclap_site "$PIP_WHEELS"/*.whl \
        && export PYTHONPATH="$PYTHONPATH:/tmp/iclap_site"
fi
{
    date -u
    nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv 2>&1 || echo "nvidia-smi: not found"
    $PY - <<'EOF'
import os, platform, torch
print("python", platform.python_version(), "| torch", torch.__version__, "| CUDA seen:", torch.cuda.is_available(),
      "| CPU cores:", os.cpu_count())
if torch.cuda.is_available():
    p = torch.cuda.get_device_properties(0)
    print("device 0:", p.name, f"{p.total_memory / 2**30:.1f} GiB", p.multi_processor_count, "SMs")
EOF
} 2>&1 | tee "$OUT/facts.txt"

$PY -m pytest tests/test_devices.py -q -p no:cacheprovider 2>&1 | tee "$OUT/device_tests.log"
device_rc=${PIPESTATUS[0]}
echo "device tests: exit $device_rc"

# the whole suite where its packages import, else the tests that need only the core packages
if $PY -c "import hydra, serial, rosbags, mahotas" 2>/dev/null; then
    suite=(tests)
else
    echo "hydra-core / pyserial / rosbags / mahotas missing: the registration and recognizer tests only"
    suite=(tests/test_registration*.py tests/test_recognizers.py tests/test_index_tuning.py)
fi
jobs=$($PY -c "import os; print(min(8, os.cpu_count() or 1))")
$PY -m pytest "${suite[@]}" -q -p no:cacheprovider -n "$jobs" 2>&1 | tail -40 | tee "$OUT/suite.log"
echo "test suite: exit ${PIPESTATUS[0]}"

$PY experiments/bench_device.py "${QUICK[@]}" --out "$OUT/bench_device.json" 2>&1 | tee "$OUT/bench_device.log"
echo "bench_device: exit ${PIPESTATUS[0]}"
exit "$device_rc"
