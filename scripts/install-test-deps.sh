#!/bin/sh
# System packages the test suite needs beyond pip: Debian's chromium for the real-browser
# test of the Rerun web viewer, and iproute2 (`ip`) for the link-cut test between network
# namespaces (tests/test_faults_netns.py; slim Debian images lack it). Idempotent: installs
# only what is missing.
set -eu
need=""
[ -x /usr/bin/chromium ] || need="$need chromium"
command -v ip >/dev/null 2>&1 || need="$need iproute2"
if [ -z "$need" ]; then
    echo "install-test-deps: chromium and iproute2 already installed"
    exit 0
fi
if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
$SUDO apt-get update
# shellcheck disable=SC2086  # $need is a list of package names
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y --no-install-recommends $need
echo "install-test-deps: installed$need"
