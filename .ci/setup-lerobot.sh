#!/usr/bin/env bash
# Create .venv-lerobot: the real lerobot 0.4.4 on a CPU torch, for the compatibility tests and the
# first-frames benchmark. Idempotent: a venv that already imports lerobot's dataset class is kept.
#
# Why not `pip install lerobot`: lerobot 0.4.4 declares torch<2.11 and torchvision<0.26, which
# would pull a multi-GB CUDA torch. We install a CPU torch, then lerobot and the torch add-ons
# without their dependencies, then what `lerobot.datasets.lerobot_dataset` needs to import and to
# create and load datasets (the list in PLATFORM.md is enough; the rest of lerobot's
# dependencies, such as wandb, rerun or gymnasium, are for policies and robots).
# Two snags are worked around inside the venv (see docs/formats-lerobot.md):
#   - torchvision from PyPI registers fake kernels that CPU torch 2.13 rejects on import
#     ("operator torchvision::nms does not exist"): a sitecustomize.py makes
#     torch.library.register_fake a no-op while torchvision is imported;
#   - torchcodec needs FFmpeg 7 shared libraries by their standard sonames: we symlink the copies
#     inside PyAV's wheel (av.libs/) into .venv-lerobot/ffmpeg-libs, which the tests put on
#     LD_LIBRARY_PATH (scripts also get it from `lerobot_env` in tests/lerobot_compat/).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${LEROBOT_VENV:-$ROOT/.venv-lerobot}"
PY="$VENV/bin/python"
LIBS="$VENV/ffmpeg-libs"

check() {
  [ -x "$PY" ] || return 1
  local hf rc=0
  hf="$(mktemp -d)"
  LD_LIBRARY_PATH="$LIBS${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" HF_HUB_OFFLINE=1 \
    HF_DATASETS_OFFLINE=1 HF_HOME="$hf" "$PY" -c '
import torchvision, torchcodec.decoders  # both snags
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
' >/dev/null 2>&1 || rc=$?
  rm -rf "$hf"
  return $rc
}

if check; then
  echo "setup-lerobot: $VENV is ready"
  exit 0
fi

# pip warns once per package that the local index has no folder for it, and its resolver lists
# lerobot's declared bounds (torch<2.11, torchvision<0.26, ...) that we override on purpose:
# noise, not problems.
pip_quiet() {
  "$@" 2> >(grep -v -e "is ignored: it is neither a file nor a directory" \
    -e "^lerobot 0.4.4 requires" -e "dependency resolver does not currently" >&2)
}

echo "setup-lerobot: creating $VENV" >&2
rm -rf "$VENV"
python3.11 -m venv "$VENV"
PIP=(pip_quiet "$PY" -m pip install --quiet --disable-pip-version-check)

"${PIP[@]}" "torch==2.13.0"
"${PIP[@]}" --no-deps "lerobot==0.4.4" "torchvision==0.28.0" "torchcodec==0.13.0"
# What lerobot.datasets imports, within lerobot's own bounds where it states them.
"${PIP[@]}" "datasets>=4,<5" "huggingface-hub>=0.34.2,<0.36" "av>=15,<16" \
  "accelerate>=1.10,<2" "packaging>=24.2,<26" pillow
# What lerobot.policies.factory imports (loading a policy checkpoint: `record --policy
# lerobot:PATH`, stagecraft_cli/sim/lerobot_policy.py), within lerobot's own bounds.
"${PIP[@]}" "draccus==0.10.0" "einops>=0.8,<0.9" "imageio>=2.34,<3" "diffusers>=0.27.2,<0.36" \
  "pyserial>=3.5,<4" "deepdiff>=7.0.1,<9" "termcolor>=2.4,<4" "jsonlines>=4,<5" \
  "gymnasium>=1.1.1,<2"

SITE="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"

# Snag 1: torchvision's fake-kernel registration against CPU torch.
cp "$ROOT/tests/lerobot_compat/venv_sitecustomize.py" "$SITE/sitecustomize.py"

# Snag 2: FFmpeg 7 sonames for torchcodec, from PyAV's bundled copies.
AVLIBS="$SITE/av.libs"
mkdir -p "$LIBS"
for so in "$AVLIBS"/*.so*; do
  base="$(basename "$so")"
  # the libraries find each other by their hashed names: link those too
  ln -sf "$so" "$LIBS/$base"
  # libavcodec-1a2b3c4d.so.61.19.100 -> libavcodec.so.61
  stem="${base%%-*}"
  major="$(echo "$base" | sed -n 's/.*\.so\.\([0-9]*\).*/\1/p')"
  [ -n "$major" ] || continue
  ln -sf "$so" "$LIBS/$stem.so.$major"
done

if check; then
  echo "setup-lerobot: $VENV is ready"
else
  echo "setup-lerobot: $VENV was built but lerobot still does not import; run:" >&2
  echo "  LD_LIBRARY_PATH=$LIBS $PY -c 'from lerobot.datasets.lerobot_dataset import LeRobotDataset'" >&2
  exit 1
fi
