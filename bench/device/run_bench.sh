#!/bin/bash
# GPU benchmarks; $1 = which set. Outputs under $OUT.
export PYTHONPATH=/tmp/site WARPDEFORM_ASSETS=/tmp/assets
rm -rf /tmp/b && cp -r bench /tmp/b && cd /tmp/b
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
case "$1" in
  deform) python3 bench_deform.py --device cuda:0 --sizes 10000,100000,1000000,4000000 --repeats 7
          python3 bench_scaling.py --device cuda:0 --sizes 10000,100000,1000000,4000000,16000000 --repeats 5 --plot $OUT/scaling_cuda.png ;;
  scaling) python3 bench_scaling.py --device cuda:0 --sizes 10000,100000,1000000,4000000,16000000 --repeats 5 --block ${2:-8} --plot $OUT/scaling_cuda.png ;;
  bake)   python3 bench_bake.py --device cuda:0 --repeats 3 ;
          python3 bench_bake.py --device cuda:0 --repeats 1 --dense-points 0 --big-points 1000000 --big-frames ${2:-200} ;;
  bakethread) python3 bench_bake.py --device cuda:0 --repeats 3 --author-thread ;
          python3 bench_bake.py --device cuda:0 --repeats 1 --dense-points 0 --big-points 1000000 --big-frames ${2:-200} --author-thread ;;
  crowd)  python3 bench_bake.py --device cuda:0 --repeats 1 --dense-points 0 --crowd 100 ;;
  other)  python3 bench_gbuffer.py --device cuda:0 ; python3 bench_binding.py --device cuda:0 --repeats 3 ;
          python3 bench_sculpt.py --device cuda:0 ; python3 bench_edits.py --device cuda:0 ;;
esac
