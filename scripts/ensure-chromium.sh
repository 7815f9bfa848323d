#!/usr/bin/env bash
# Debian's chromium renders the stats report in the tests; install it once if it is missing.
set -u
command -v chromium >/dev/null 2>&1 && exit 0
SUDO=""
[ "$(id -u)" -ne 0 ] && command -v sudo >/dev/null 2>&1 && SUDO="sudo"
if command -v apt-get >/dev/null 2>&1; then
  $SUDO apt-get update -qq >/dev/null 2>&1 || true
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null 2>&1 || true
fi
command -v chromium >/dev/null 2>&1 || echo "warning: chromium could not be installed; the report's browser test will be skipped" >&2
exit 0
