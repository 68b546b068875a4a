#!/usr/bin/env bash
# Sets up everything on a fresh machine: system libraries, .venv/ at the repo root, torch from the
# local wheel store, and the project in editable mode with its dev tools. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
dpkg -s libusb-1.0-0 >/dev/null 2>&1 || need_apt+=(libusb-1.0-0)
dpkg -s libgomp1 >/dev/null 2>&1 || need_apt+=(libgomp1)
dpkg -s chromium >/dev/null 2>&1 || need_apt+=(chromium)  # the dashboard test's headless browser
dpkg -s chromium-driver >/dev/null 2>&1 || need_apt+=(chromium-driver)
dpkg -s postgresql >/dev/null 2>&1 || need_apt+=(postgresql)  # the service's test on a real PostgreSQL server
if ((${#need_apt[@]})); then
  echo "[setup] apt-get install ${need_apt[*]}"
  SUDO=""; [[ $(id -u) -ne 0 ]] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}"
fi

# No wheel cache: torch and its CUDA libraries are ~4 GB of wheels, and a cached copy beside the installed
# ~9 GB venv is what fills a small disk.
export PIP_NO_CACHE_DIR=1
need_kb=$((11 * 1024 * 1024))
free_kb=$(df -Pk . | awk 'NR == 2 {print $4}')
if [[ ! -x .venv/bin/python && ${free_kb:-0} -lt $need_kb ]]; then
  echo "[setup] warning: $((free_kb / 1024 / 1024)) GiB free here; a new .venv takes about 9 GiB (torch with its CUDA libraries)" >&2
fi

PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
if [[ ! -x .venv/bin/python ]]; then
  echo "[setup] creating .venv with $PY"
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# Pinned first and on their own: an unpinned torch pulls a multi-GB download.
if ! .venv/bin/python -c "import torch, torchvision; assert torch.__version__.startswith('2.14.1')" 2>/dev/null; then
  echo "[setup] installing torch==2.14.1 torchvision==0.29.1"
  .venv/bin/python -m pip install -q torch==2.14.1 torchvision==0.29.1
fi
echo "[setup] installing uavscan"
.venv/bin/python -m pip install -q -e ".[dev]"
# MAVProxy (dev extra) pulls the GUI build of OpenCV, which overwrites the headless build's cv2 and needs
# libGL at import; reinstalling the headless wheel last puts its cv2 back (both share the cv2/ folder).
if .venv/bin/python -m pip show -q opencv-python >/dev/null 2>&1; then
  v=$(.venv/bin/python -m pip show opencv-python-headless | sed -n 's/^Version: //p')
  .venv/bin/python -m pip install -q --force-reinstall --no-deps "opencv-python-headless==$v"
fi
# the served network's ONNX graphs, exported once from the shipped weights (cached by their bytes), so the
# first mission does not wait for the export
echo "[setup] building the perception network's ONNX graphs"
.venv/bin/python -m perception.infer --mc 4 >/dev/null
echo "[setup] done: .venv/bin/uavscan --help"
