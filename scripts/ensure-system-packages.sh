#!/usr/bin/env bash
# Debian packages the tests use, installed once if missing: chromium renders the stats
# report; libfreeimage3 lets imageio's FreeImage plugin read depth.exr as other users' tools do.
set -u
export PATH="$PATH:/usr/sbin:/sbin"  # ldconfig lives there; a bare shell (env -i) has no sbin on PATH
missing=()
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
ldconfig -p 2>/dev/null | grep -q libfreeimage || missing+=(libfreeimage3)
[ ${#missing[@]} -eq 0 ] && exit 0
SUDO=""
[ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq >/dev/null 2>&1 || true
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null 2>&1 || true
fi
command -v chromium >/dev/null 2>&1 || echo "warning: chromium could not be installed; the report's browser test will be skipped" >&2
ldconfig -p 2>/dev/null | grep -q libfreeimage || echo "warning: libfreeimage3 could not be installed; the imageio EXR test will be skipped" >&2
exit 0
