#!/usr/bin/env bash
# Fresh machine to test results: venv with Python 3.12, install, run the whole suite offline.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
python -m pytest -q tests "$@"
