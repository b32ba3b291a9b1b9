#!/bin/sh
# Regenerate kortex_pb2.py/.pyi beside this script (needs grpcio-tools: pip install 'nbs-edge[dev]').
set -e
cd "$(dirname "$0")"
exec "${PYTHON:-python3}" generate.py "$@"
