#!/bin/bash
# Runs from the checkout root on the device machine after .gpu1-5 were copied into /tmp/whl.
set -e
mkdir -p /tmp/whl && cp -r .gpu4/* /tmp/whl/ 2>/dev/null || true
cd /tmp/whl && cat warp.part.0 warp.part.1 warp.part.2 warp.part.3 > warp_lang-1.20.1-py3-none-manylinux_2_28_x86_64.whl
python3 -m pip install -q --no-index --no-deps --target /tmp/site /tmp/whl/*.whl /tmp/whl/cur/*.whl 2>&1 | tail -3
mkdir -p /tmp/assets && cp /tmp/whl/assets/* /tmp/assets/
PYTHONPATH=/tmp/site python3 -c "import warp as wp, pxr, warpdeform; wp.init(); print(wp.get_cuda_devices(), warpdeform.__file__)"
nvidia-smi --query-gpu=name,memory.total,clocks.max.memory --format=csv
