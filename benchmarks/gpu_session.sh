#!/bin/bash
# One device call (the `device` tool's run, from the repository root, with `carry: [".whl"]`): the fused
# Pallas kernel against the engine, the sweep's steady state and the engine vs the bare prototype, on the GPU;
# results under $OUT.  The device machine has no network: .whl holds the tomli-w wheel the sweep needs, made with
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#       --platform manylinux2014_x86_64 -d .whl tomli-w==1.2.0
python3 -m pip install -q --no-index --no-deps --target /tmp/site .whl/*.whl
export PYTHONPATH=/tmp/site:$PWD
nvidia-smi --query-gpu=name,memory.total --format=csv | tee $OUT/gpu.txt
python3 -c "import jax, jaxlib; print(jax.__version__, jaxlib.__version__, jax.devices())" 2>&1 | tee -a $OUT/gpu.txt
echo "== fused" ; timeout 230 python3 -m benchmarks.fused_bench --out $OUT/fused-gpu.json > $OUT/fused.log 2>&1; echo "rc $?" >> $OUT/fused.log; tail -30 $OUT/fused.log
echo "== sweep"; timeout 200 python3 -m benchmarks.sweep_speed --rounds 2 --seeds 16384 --only steady --out $OUT/sweep-speed-gpu.json > $OUT/sweep.log 2>&1; echo "rc $?" >> $OUT/sweep.log; tail -15 $OUT/sweep.log
echo "== hw"; timeout 140 python3 -m benchmarks.hw_profile --device gpu --rounds 1 --out $OUT/hw-gpu.json > $OUT/hw.log 2>&1; echo "rc $?" >> $OUT/hw.log; tail -15 $OUT/hw.log
