#!/usr/bin/env bash
# What the documentation site needs: the docs extra (mkdocs-material, mkdocstrings, playwright) and
# Debian's chromium, which the browser test of the site drives (tests/e2e/test_docs_site.py).
set -euo pipefail
cd "$(dirname "$0")/.."
pip install -e ".[docs]"
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""
    if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
    $SUDO apt-get update
    $SUDO env DEBIAN_FRONTEND=noninteractive apt-get install -y chromium
  else
    echo "setup_docs: install chromium with your system's package manager (the browser test needs it)" >&2
    exit 1
  fi
fi
