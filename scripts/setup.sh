#!/usr/bin/env bash
# Install everything ttp_rl needs on a fresh machine (Debian 12, Python 3.11, CPU), idempotently.
#
#   bash scripts/setup.sh            # the venv at .venv with every extra, plus the Vulkan driver
#
# What it does, in order:
#   1. creates .venv (Python 3.11) if missing;
#   2. installs torch==2.13.0 FIRST: the CPU build that lies on this machine's disk. An unpinned torch
#      (or a range that admits a newer release) would pull a multi-GB CUDA build;
#   3. installs ttp_rl in editable mode with its extras (sim, viz, vlm, logging, dev); skipped when
#      pyproject.toml has not changed since the last successful run (a stamp in .venv);
#   4. installs a Vulkan driver SAPIEN accepts (scripts/install_vulkan.sh: Mesa lavapipe from
#      Debian's bookworm-backports, extracted privately; the system stays untouched).
# Environment: TTP_RL_VENV (default .venv), TTP_RL_PYTHON (default python3.11 or python3),
# TTP_RL_SETUP_NEED_GIB (free space a fresh install asks for, default 5),
# TTP_RL_SKIP_VULKAN=1 to skip step 4.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
venv="${TTP_RL_VENV:-$root/.venv}"
log() { printf '[setup] %s\n' "$*" >&2; }

py="${TTP_RL_PYTHON:-}"
if [ -z "$py" ]; then
  if command -v python3.11 >/dev/null 2>&1; then py=python3.11; else py=python3; fi
fi
if ! "$py" -c 'import sys; sys.exit(0 if sys.version_info[:2] == (3, 11) else 1)'; then
  log "ttp_rl needs Python 3.11; '$py' is $("$py" --version 2>&1). Set TTP_RL_PYTHON."
  exit 1
fi

# A fresh install needs room: torch and the extras take about 3.6 GiB in the venv, the Vulkan
# driver, datasets and compile caches some more. Fail here, with the numbers, rather than deep
# inside pip with "No space left on device".
need_gib="${TTP_RL_SETUP_NEED_GIB:-5}"
stamp="$venv/.ttp_rl-installed"  # written after a successful install (step 3)
if [ ! -f "$stamp" ]; then
  probe="$venv"; while [ ! -e "$probe" ]; do probe="$(dirname "$probe")"; done
  free_kib="$(df -Pk "$probe" | awk 'NR == 2 {print $4}')"
  if [ "$free_kib" -lt $((need_gib * 1024 * 1024)) ]; then
    log "only $((free_kib / 1024)) MiB free on the file system of $probe; a fresh install of" \
        "ttp_rl needs about ${need_gib} GiB there (torch and the extras take ~3.6 GiB)." \
        "Free some space, or point TTP_RL_VENV at a larger disk."
    exit 1
  fi
fi

if [ ! -x "$venv/bin/python" ]; then
  log "creating $venv"
  "$py" -m venv "$venv"
fi
pip=("$venv/bin/python" -m pip --disable-pip-version-check)

if ! "$venv/bin/python" -c 'import torch, sys; sys.exit(0 if torch.__version__.startswith("2.13.") else 1)' 2>/dev/null; then
  log "installing torch==2.13.0 (CPU build)"
  "${pip[@]}" install -q "torch==2.13.0"
fi

want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  log "installing ttp_rl and its extras"
  "${pip[@]}" install -q -e ".[sim,viz,vlm,logging,dev]"
  "${pip[@]}" check
  echo "$want" > "$stamp"
else
  log "python packages up to date"
fi

if [ "${TTP_RL_SKIP_VULKAN:-0}" != "1" ]; then
  bash "$root/scripts/install_vulkan.sh"
fi
log "done: $("$venv/bin/python" -c 'import torch, torchrl, ttp_rl; print("torch", torch.__version__, "torchrl", torchrl.__version__, "ttp_rl", ttp_rl.__version__)')"
