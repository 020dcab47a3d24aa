"""Make SAPIEN find a Vulkan device and ManiSkill find its assets, without prompts.

SAPIEN needs a Vulkan device even for state-only simulation. On a CPU-only Debian 12 machine the
driver that works is Mesa 25's lavapipe, which ``scripts/install_vulkan.sh`` extracts privately
into ``${TTP_RL_CACHE:-~/.cache/ttp_rl}/vulkan`` (with an ICD json pointing at it by absolute
path). :func:`ensure_vulkan` points the Vulkan loader at that ICD and preloads the private libdrm
libraries with ``ctypes`` (``RTLD_GLOBAL``), so the ICD's dependencies resolve without
``LD_LIBRARY_PATH`` (which glibc reads only at process start). It must run before ``sapien`` is
imported; every ttp_rl module that imports sapien / mani_skill calls it first.

:func:`ensure_maniskill_assets` sets ``MS_ASSET_DIR`` / ``MS_SKIP_ASSET_DOWNLOAD_PROMPT`` so that
ManiSkill never prompts, and :func:`check_assets` turns a missing asset into a clear error.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import sys
from pathlib import Path

__all__ = [
    "VulkanUnavailableError",
    "MissingAssetError",
    "cache_dir",
    "private_icd_path",
    "ensure_vulkan",
    "ensure_maniskill_assets",
    "check_assets",
    "import_sapien",
]

logger = logging.getLogger(__name__)

INSTALL_HINT = "run `bash scripts/install_vulkan.sh` (from the ttp_rl repository root)"
_ICD_ENV_VARS = ("VK_ICD_FILENAMES", "VK_DRIVER_FILES")
# Libraries the private lavapipe build expects newer than Debian 12's; preloaded in this order.
_PRELOAD = ("libdrm.so.2", "libdrm_amdgpu.so.1")
_state: dict[str, object] = {}


class VulkanUnavailableError(RuntimeError):
    """No Vulkan driver that SAPIEN accepts is reachable."""


class MissingAssetError(FileNotFoundError):
    """A ManiSkill asset is not on disk (and ttp_rl never lets ManiSkill prompt to download it)."""


def cache_dir() -> Path:
    """ttp_rl's cache folder: ``$TTP_RL_CACHE`` or ``~/.cache/ttp_rl``."""
    return Path(os.environ.get("TTP_RL_CACHE", Path.home() / ".cache" / "ttp_rl"))


def private_icd_path() -> Path:
    """Where ``scripts/install_vulkan.sh`` writes its ICD json."""
    return cache_dir() / "vulkan" / "lvp_icd.json"


def _icd_library(icd: Path) -> Path:
    import json

    try:
        data = json.loads(icd.read_text())
        return Path(data["ICD"]["library_path"])
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise VulkanUnavailableError(
            f"Vulkan ICD file {str(icd)!r} is unreadable or malformed ({err}); {INSTALL_HINT}"
        ) from err


def _loader_present() -> bool:
    if ctypes.util.find_library("vulkan"):
        return True
    try:
        ctypes.CDLL("libvulkan.so.1")
    except OSError:
        return False
    return True


def ensure_vulkan() -> str:
    """Point the Vulkan loader at a driver SAPIEN accepts; call before ``import sapien``.

    - If ``VK_ICD_FILENAMES`` or ``VK_DRIVER_FILES`` is already set, it is respected (after
      checking that the files it names exist).
    - Else, if the private ICD from ``scripts/install_vulkan.sh`` exists, both variables are set
      to it and its private libdrm libraries are preloaded globally.
    - Else a :class:`VulkanUnavailableError` says how to install it.

    Idempotent and cheap after the first call.

    Returns:
        The ICD path(s) in use (``os.pathsep``-separated as in the environment variables).

    Raises:
        VulkanUnavailableError: no loader, no ICD, or a broken ICD.
    """
    if "icd" in _state:
        return str(_state["icd"])
    if not _loader_present():
        raise VulkanUnavailableError(
            "the Vulkan loader libvulkan.so.1 is not installed (Debian package libvulkan1); "
            + INSTALL_HINT
        )
    preset = next((os.environ[v] for v in _ICD_ENV_VARS if os.environ.get(v)), None)
    if preset is not None:
        missing = [p for p in preset.split(os.pathsep) if p and not Path(p).exists()]
        if missing:
            raise VulkanUnavailableError(
                f"the Vulkan ICD file(s) {missing!r} named by VK_ICD_FILENAMES/VK_DRIVER_FILES do "
                f"not exist; unset them or {INSTALL_HINT}"
            )
        _state["icd"] = preset
        return preset
    icd = private_icd_path()
    if not icd.exists():
        raise VulkanUnavailableError(
            f"no Vulkan driver that SAPIEN accepts: {str(icd)!r} does not exist (Debian 12's own "
            f"lavapipe is too old for SAPIEN); {INSTALL_HINT}"
        )
    lib = _icd_library(icd)
    if not lib.exists():
        raise VulkanUnavailableError(
            f"the Vulkan ICD {str(icd)!r} points at {str(lib)!r}, which does not exist; "
            f"{INSTALL_HINT}"
        )
    if "sapien" in sys.modules:
        logger.warning("ensure_vulkan() called after sapien was imported; it may not take effect")
    for name in _PRELOAD:
        path = lib.parent / name
        if path.exists():
            try:
                ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
            except OSError as err:
                raise VulkanUnavailableError(
                    f"cannot preload {str(path)!r} for the private lavapipe ({err}); {INSTALL_HINT}"
                ) from err
    for var in _ICD_ENV_VARS:
        os.environ[var] = str(icd)
    _state["icd"] = str(icd)
    logger.debug("Vulkan ICD: %s", icd)
    return str(icd)


def ensure_maniskill_assets() -> Path:
    """Set ``MS_ASSET_DIR`` (default ``<cache>/maniskill``) and ``MS_SKIP_ASSET_DOWNLOAD_PROMPT``.

    Existing values are kept. Call before ``import mani_skill`` (it reads them at import).

    Returns:
        The asset folder.
    """
    os.environ.setdefault("MS_ASSET_DIR", str(cache_dir() / "maniskill"))
    os.environ.setdefault("MS_SKIP_ASSET_DOWNLOAD_PROMPT", "1")
    return Path(os.environ["MS_ASSET_DIR"])


def check_assets(*paths: str | os.PathLike, what: str) -> None:
    """Raise :class:`MissingAssetError` naming each missing file, instead of a ManiSkill prompt.

    Args:
        *paths: files the task needs.

    Keyword Args:
        what: what needs them (e.g. the env id), for the message.
    """
    missing = [str(p) for p in paths if not Path(p).exists()]
    if missing:
        raise MissingAssetError(
            f"{what} needs asset(s) {missing!r}, which are not on disk. ttp_rl's tasks use only the "
            f"assets bundled with the mani-skill wheel: reinstall it with "
            f"`pip install --force-reinstall --no-deps mani-skill==3.0.1`, or download with "
            f"`python -m mani_skill.utils.download_asset <id>` (MS_ASSET_DIR="
            f"{os.environ.get('MS_ASSET_DIR')!r})"
        )


def import_sapien():
    """``ensure_vulkan()`` + ``ensure_maniskill_assets()``, then import and return ``sapien``."""
    ensure_vulkan()
    ensure_maniskill_assets()
    import sapien

    return sapien
