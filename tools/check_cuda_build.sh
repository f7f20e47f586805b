#!/usr/bin/env bash
# Type-checks cofl-model with the `cuda` feature on a machine without a GPU or CUDA install:
# fetches NVIDIA's CUDA compiler wheels from PyPI into a temporary directory, compiles Candle's
# CUDA kernels to PTX with them and runs `cargo check --features cuda --all-targets` in a
# separate target directory. Linking and running need the CUDA driver and cuBLAS/cuRAND/NVRTC,
# which this does not provide.
#
#     tools/check_cuda_build.sh [COMPUTE_CAP]     # default 90 (H100)
set -euo pipefail
cap="${1:-90}"
root="$(cd "$(dirname "$0")/.." && pwd)"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m pip download --quiet --no-deps -d "$work/whl" \
    nvidia-cuda-nvcc nvidia-nvvm nvidia-cuda-runtime nvidia-cuda-cccl nvidia-cuda-crt
for w in "$work"/whl/*.whl; do python3 -m zipfile -e "$w" "$work/x"; done
cuda="$work/x/nvidia/cu13"
chmod +x "$cuda"/bin/* "$cuda"/nvvm/bin/*
version="$("$cuda/bin/nvcc" --version | sed -n 's/.*release \([0-9]*\)\.\([0-9]*\),.*/\1 \2/p')"
read -r major minor <<<"$version"
# cudarc knows CUDA releases up to the one it was published with; newer compilers build the
# same kernels, so the bindings of the newest release it knows are used (13.4 for cudarc 0.19).
if [ "$major" -eq 13 ] && [ "$minor" -gt 4 ]; then minor=4; fi
cd "$root"
PATH="$cuda/bin:$PATH" CUDA_ROOT="$cuda" CUDA_PATH="$cuda" CUDA_COMPUTE_CAP="$cap" \
    CUDARC_CUDA_VERSION="${major}0${minor}0" CARGO_TARGET_DIR="${CUDA_CHECK_TARGET:-$work/target}" \
    cargo check -p cofl-model --features cuda --all-targets
echo "check_cuda_build: cofl-model type-checks with --features cuda (CUDA ${major}.${minor} bindings, sm_${cap})"
