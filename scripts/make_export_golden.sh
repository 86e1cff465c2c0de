#!/usr/bin/env bash
# Write tests/data/export anew: the export test trains its tiny models (one per export case), exports them and
# stores each checkpoint, model.safetensors, the inputs and the outputs of the independent
# NumPy implementation (scripts/check_export.py --write). Needs python3 with NumPy. Run it
# after a deliberate change of the export format or of the model's equations, and commit the
# result; tests/lstm.rs then checks the export against it on machines without NumPy.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -c "import numpy" || { echo "needs python3 with numpy (python3 -m pip install numpy)" >&2; exit 1; }
ROADSENSE_WRITE_EXPORT_GOLDEN=1 cargo test --release --test lstm \
  exported_weights_reproduce_the_outputs_in_an_independent_implementation -- --exact
echo "golden files written to tests/data/export"
