#!/usr/bin/env bash
# The prepared device check: bench/gpu_check.py within five minutes; its page goes to $OUT (or here).
set -euo pipefail
cd "$(dirname "$0")/.."
python -c "import letsmap" 2>/dev/null || pip install --quiet -e . || {
    echo "gpu_check: letsmap is not importable and 'pip install -e .' failed (no package index?)" >&2
    exit 1
}
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
timeout 300 python bench/gpu_check.py --out "${OUT:-.}" "$@"
