#!/bin/bash
# The CUDA half of the test suite (tests parametrised by device, cuda:0 ids) from the checkout's tests/.
export PYTHONPATH=/tmp/site WARPDEFORM_ASSETS=/tmp/assets
rm -rf /tmp/t && cp -r tests /tmp/t && cp pyproject.toml /tmp/t/ && cd /tmp/t
timeout ${1:-400} python3 -m pytest -q -p no:cacheprovider -x --device cuda:0 -k "cuda" . 2>&1 | tail -30
