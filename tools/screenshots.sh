#!/usr/bin/env bash
# Screenshots of the built site (site/, from `make docs` or `make docs-quick`) in headless
# Chromium (Debian: apt-get install chromium), at a desktop and a phone width, into
# docs/screenshots/. The site is served over HTTP as a reader would (search works).
#   tools/screenshots.sh [SITE_DIR] [OUT_DIR]
set -euo pipefail
site=${1:-site}
out=${2:-docs/screenshots}
browser=$(command -v chromium || command -v chromium-browser || command -v google-chrome) || {
  echo "no Chromium found (apt-get install chromium)" >&2; exit 1; }
mkdir -p "$out"
port=8765
python3 -m http.server -d "$site" "$port" >/dev/null 2>&1 &
server=$!
trap 'kill $server' EXIT
sleep 1
profile=$(mktemp -d)
shoot() {  # name path width height
  "$browser" --headless --no-sandbox --disable-gpu --disable-background-networking \
    --disable-component-update --disable-sync --no-first-run --hide-scrollbars \
    --user-data-dir="$profile" --window-size="$3,$4" --virtual-time-budget=5000 \
    --screenshot="$out/$1-$3.png" "http://localhost:$port/$2" >/dev/null 2>&1
  echo "$out/$1-$3.png"
}
for width in 1280 375; do
  height=$([ "$width" = 1280 ] && echo 2400 || echo 3000)
  shoot home index.html "$width" "$height"
  shoot getting-started getting-started.html "$width" "$height"
  shoot how-to-own-data how-to/own-data.html "$width" "$height"
  shoot design how-to/design.html "$width" "$height"
  shoot api-fit reference/api/fit.html "$width" "$height"
done
