#!/usr/bin/env bash
# Renders a run's report.html in headless Chromium and saves a screenshot, to check that the
# page renders (pictures decoded, tables laid out) without opening a browser.
#   scripts/report_screenshot.sh RUN_DIR/report.html [OUT.png] [HEIGHT]
# Needs Debian's chromium (apt-get install chromium). The flags keep it off the network.
set -euo pipefail
page="$(realpath "$1")"
out="$(realpath -m "${2:-${1%.html}.png}")"
height="${3:-7000}"
profile="$(mktemp -d)"
trap 'rm -rf "$profile"' EXIT
chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run \
  --disable-background-networking --disable-component-update --disable-sync \
  --hide-scrollbars --user-data-dir="$profile" --window-size="1280,$height" \
  --screenshot="$out" "file://$page" 2>/dev/null
echo "wrote $out"
