#!/bin/sh
# System packages the test suite needs beyond pip: Debian's chromium for the real-browser
# test of the Rerun web viewer. Idempotent: does nothing when /usr/bin/chromium exists.
set -eu
if [ -x /usr/bin/chromium ]; then
    echo "install-test-deps: chromium already installed"
    exit 0
fi
if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
$SUDO apt-get update
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends chromium
echo "install-test-deps: installed $(/usr/bin/chromium --version 2>/dev/null || echo chromium)"
