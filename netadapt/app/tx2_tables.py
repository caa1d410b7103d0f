"""`python -m netadapt.app.tx2_tables CONFIG`: write the estimated Jetson TX2 tables and print their report.

The estimate itself (a roofline device model calibrated on the FastDepth paper's TX2 rows) is
netadapt.latency.roofline; this is its command.
"""

from __future__ import annotations

import argparse
import json
import sys

from netadapt.latency.roofline import DeviceModel, estimated_table, tx2_report
from netadapt.runs.config import load_config

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Write the estimated TX2 latency tables and their report.")
    parser.add_argument("config", help="experiment YAML (the model the tables cover)")
    parser.add_argument("--out", default="latency_tables", help="folder for tx2-gpu-estimated.csv and -cpu-")
    args = parser.parse_args(argv)
    cfg = load_config(args.config)
    report = tx2_report()
    for unit in ("gpu", "cpu"):
        model = DeviceModel(**report[unit]["model"])
        estimated_table(cfg, model, unit).write(f"{args.out}/tx2-{unit}-estimated.csv")
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
