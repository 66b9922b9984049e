"""The README's headless API example: a short reference run, outputs into OUT_DIR.

Usage (from the repository root): python tools/example_api.py OUT_DIR
"""
import sys

import rocketsled_mb as rs

out_dir = sys.argv[1] if len(sys.argv) > 1 else "runs/example_api"
s = rs.load("models/paper_sled.toml", ["run.duration='0.2 s'"])
result, summary = rs.run_and_write(s, out_dir, record=False)
print(summary["peaks_g"])
