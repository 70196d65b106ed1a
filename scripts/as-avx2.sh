#!/usr/bin/env bash
# Run a command as if on a machine of this kind without AVX-512 (x86-64-v3: AVX2 + FMA), on a
# machine that has it: every library that dispatches on the CPU is told to take its AVX2 path.
#   drjit (renders):     8-wide Haswell kernels instead of 16-wide AVX-512 (mirrorlab/render/backend.py)
#   OpenBLAS:            the Haswell kernels
#   numpy:               no AVX-512 loops (its SVML exp/log/arctan2/power/tan/arccos differ in the last bits)
#   OpenCV:              no AVX-512 / AVX-VNNI dispatch
#   numba:               code generated for Haswell
# Example: scripts/as-avx2.sh .venv/bin/python -m pytest -n 2 -q      (README "Determinism")
# On a machine without AVX-512 this changes nothing that matters.
set -euo pipefail
export MIRRORLAB_LLVM_TARGET="haswell:+avx,+avx2,+fma,+sse4.2,+sse4.1,+ssse3,+sse3,+sse2,+sse,+f16c,+bmi,+bmi2,+popcnt,+lzcnt,+movbe,+cx16,+64bit,+cmov,+fxsr,+mmx,+xsave:8"
export OPENBLAS_CORETYPE=Haswell
export NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"
export OPENCV_CPU_DISABLE="AVX512-SKX,AVX512-CLX,AVX_VNNI"
export NUMBA_CPU_NAME=haswell
exec "$@"
