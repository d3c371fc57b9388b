"""pytest plugin for device calls that may be cut off: writes each test's outcome and duration,
and each failure's report, as they happen (pytest's own summary comes only at the end).

    PYTHONPATH=bench:$PYTHONPATH python -m pytest -p pytest_report_log ...   # bench/gpu_suite.sh

Files (in $REPORT_DIR, default $OUT or /tmp): durations.txt ("nodeid phase outcome seconds" per
line) and failures.txt. With xdist the controller writes them, once per report.
"""
import os
from pathlib import Path


def _dir() -> Path:
    return Path(os.environ.get("REPORT_DIR") or os.environ.get("OUT") or "/tmp")


def pytest_runtest_logreport(report):
    if os.environ.get("PYTEST_XDIST_WORKER"):  # the controller receives every report too
        return
    with open(_dir() / "durations.txt", "a") as f:
        f.write(f"{report.nodeid} {report.when} {report.outcome} {report.duration:.1f}\n")
    if report.failed:
        with open(_dir() / "failures.txt", "a") as f:
            f.write(f"=== {report.nodeid} ({report.when}, {report.duration:.1f} s)\n{report.longreprtext[-6000:]}\n\n")
