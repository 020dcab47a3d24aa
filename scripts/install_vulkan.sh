#!/usr/bin/env bash
# Install a Vulkan driver that SAPIEN accepts on a CPU-only Debian 12 (bookworm) machine.
#
# Debian 12's own lavapipe (Mesa 22.3.6) lacks descriptorBindingPartiallyBound and SAPIEN refuses
# it. Mesa 25.0.7's lavapipe from bookworm-backports works. This script installs it PRIVATELY:
#   1. derives a bookworm-backports deb822 sources entry from the system's
#      /etc/apt/sources.list.d/debian.sources (the stanza whose Suites contain "bookworm"; no mirror
#      host is hard-coded),
#   2. runs apt with a private config (private sources, lists and cache) to `apt-get download`
#      mesa-vulkan-drivers, libdrm2, libdrm-amdgpu1 and any other library the lavapipe .so needs
#      that the system cannot satisfy,
#   3. `dpkg-deb -x`s them into ${TTP_RL_CACHE:-$HOME/.cache/ttp_rl}/vulkan,
#   4. writes an ICD json pointing at the extracted libvulkan_lvp.so by absolute path.
# It also makes sure the Vulkan loader (libvulkan1, normal suite) is installed system-wide.
# Idempotent: a second run finds everything in place and returns at once.
#
# Use from Python: ttp_rl.envs.vulkan.ensure_vulkan() (called by ttp_rl's env code before sapien
# is imported) points the loader at the private ICD and preloads the private libraries.
set -euo pipefail

CACHE="${TTP_RL_CACHE:-$HOME/.cache/ttp_rl}"
VK_DIR="$CACHE/vulkan"
ROOT="$VK_DIR/root"                     # extracted packages
ICD_JSON="$VK_DIR/lvp_icd.json"
STAMP="$VK_DIR/.installed"
APT_DIR="$VK_DIR/apt"                   # private apt state
SOURCES="${TTP_RL_APT_SOURCES:-/etc/apt/sources.list.d/debian.sources}"
PACKAGES=(mesa-vulkan-drivers libdrm2 libdrm-amdgpu1)
ARCH_TRIPLET="$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || echo "$(uname -m)-linux-gnu")"

log() { echo "[install_vulkan] $*" >&2; }

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

# -- 1. the Vulkan loader ------------------------------------------------------------------------
have_loader() { ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1 '; }
if ! have_loader; then
    log "installing the Vulkan loader (libvulkan1) from the system's suites"
    $SUDO apt-get update -qq >&2 || log "apt-get update reported errors; trying the install anyway"
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends libvulkan1 >&2
    have_loader || { log "ERROR: libvulkan.so.1 still missing after installing libvulkan1"; exit 1; }
fi

# -- fast path: already installed ----------------------------------------------------------------
if [ -f "$STAMP" ] && [ -f "$ICD_JSON" ]; then
    lib="$(sed -n 's/.*"library_path": *"\([^"]*\)".*/\1/p' "$ICD_JSON")"
    if [ -n "$lib" ] && [ -f "$lib" ]; then
        log "already installed: $ICD_JSON"
        echo "$ICD_JSON"
        exit 0
    fi
fi

# -- 2. private apt config for bookworm-backports -------------------------------------------------
[ -f "$SOURCES" ] || { log "ERROR: $SOURCES not found (expected Debian 12's deb822 sources)"; exit 1; }
mkdir -p "$APT_DIR/sources.list.d" "$APT_DIR/lists/partial" "$APT_DIR/cache/archives/partial" "$ROOT"
BACKPORTS="$APT_DIR/sources.list.d/backports.sources"
# Copy the stanza(s) whose Suites line has the word "bookworm", with Suites: bookworm-backports.
awk -v RS= -v ORS='\n\n' '
    {
        n = split($0, lines, "\n"); hit = 0
        for (i = 1; i <= n; i++)
            if (lines[i] ~ /^Suites:/ && (" " substr(lines[i], 8) " ") ~ /[ \t]bookworm[ \t]/) hit = 1
        if (!hit) next
        out = ""
        for (i = 1; i <= n; i++) {
            line = lines[i]
            if (line ~ /^Suites:/) line = "Suites: bookworm-backports"
            out = out line "\n"
        }
        printf "%s\n", out
    }' "$SOURCES" > "$BACKPORTS"
grep -q '^Suites: bookworm-backports' "$BACKPORTS" || {
    log "ERROR: no stanza with Suites containing 'bookworm' in $SOURCES"; exit 1; }
log "derived sources entry: $(grep '^URIs' "$BACKPORTS" | head -1)"

APT_OPTS=(
    -o "Dir::Etc::SourceParts=$APT_DIR/sources.list.d"
    -o "Dir::Etc::SourceList=/dev/null"
    -o "Dir::State::Lists=$APT_DIR/lists"
    -o "Dir::Cache=$APT_DIR/cache"
    -o "Dir::State::status=/var/lib/dpkg/status"
    -o "APT::Get::List-Cleanup=0"
)
# as root, apt drops to the _apt user for downloads, which cannot write into a private folder
if [ "$(id -u)" -eq 0 ]; then APT_OPTS+=(-o "APT::Sandbox::User=root"); fi
log "apt-get update (private lists)"
apt-get "${APT_OPTS[@]}" update -qq

# -- 3. download + extract -------------------------------------------------------------------------
DEB_DIR="$APT_DIR/debs"
mkdir -p "$DEB_DIR"
fetch_and_extract() {
    local pkg
    for pkg in "$@"; do
        if ls "$DEB_DIR/${pkg}_"*.deb >/dev/null 2>&1; then continue; fi
        log "downloading $pkg"
        (cd "$DEB_DIR" && apt-get "${APT_OPTS[@]}" download "$pkg/bookworm-backports" -qq) \
            || (cd "$DEB_DIR" && apt-get "${APT_OPTS[@]}" download "$pkg" -qq)
    done
    for deb in "$DEB_DIR"/*.deb; do dpkg-deb -x "$deb" "$ROOT"; done
}
fetch_and_extract "${PACKAGES[@]}"

LIBDIR="$ROOT/usr/lib/$ARCH_TRIPLET"
LVP="$LIBDIR/libvulkan_lvp.so"
[ -f "$LVP" ] || { log "ERROR: $LVP not found after extraction"; exit 1; }

# Any library the lvp .so needs that neither the extracted folder nor the system provides:
# find which backports package ships it and fetch that too (a few rounds at most).
for _round in 1 2 3; do
    missing="$(LD_LIBRARY_PATH="$LIBDIR" ldd -r "$LVP" 2>&1 | awk '/not found/ && !/symbol/ {print $1}')"
    [ -z "$missing" ] && break
    extra=()
    for so in $missing; do
        # a library's soname maps to its Debian package name: libFoo.so.N -> libfooN (or libfoo-N)
        base="${so%%.so*}"; ver="${so##*.so.}"; base="${base,,}"
        for cand in "${base}${ver}" "${base}-${ver}" "${base}${ver}t64"; do
            if apt-cache "${APT_OPTS[@]}" show "$cand" >/dev/null 2>&1; then extra+=("$cand"); break; fi
        done
    done
    [ "${#extra[@]}" -eq 0 ] && { log "ERROR: unresolved libraries for lavapipe: $missing"; exit 1; }
    log "extra packages for unresolved $missing: ${extra[*]}"
    fetch_and_extract "${extra[@]}"
done
missing="$(LD_LIBRARY_PATH="$LIBDIR" ldd -r "$LVP" 2>&1 | awk '/not found/ && !/symbol/ {print $1}')"
[ -z "$missing" ] || { log "ERROR: unresolved libraries for lavapipe: $missing"; exit 1; }
undefined="$(LD_LIBRARY_PATH="$LIBDIR" ldd -r "$LVP" 2>&1 | grep -c 'undefined symbol' || true)"
[ "$undefined" = "0" ] || { log "ERROR: lavapipe has $undefined undefined symbols (see ldd -r $LVP)"; exit 1; }

# -- 4. the ICD json ------------------------------------------------------------------------------
src_json="$(ls "$ROOT"/usr/share/vulkan/icd.d/lvp_icd*.json 2>/dev/null | head -1)"
api="1.3.0"
if [ -n "$src_json" ]; then
    api="$(sed -n 's/.*"api_version": *"\([^"]*\)".*/\1/p' "$src_json" | head -1)"
fi
cat > "$ICD_JSON" <<JSON
{
    "ICD": {
        "api_version": "${api:-1.3.0}",
        "library_path": "$LVP"
    },
    "file_format_version": "1.0.0"
}
JSON
date -u +%FT%TZ > "$STAMP"
log "installed lavapipe $(ls "$DEB_DIR"/mesa-vulkan-drivers_*.deb | xargs -n1 basename)"
log "ICD: $ICD_JSON"
echo "$ICD_JSON"
