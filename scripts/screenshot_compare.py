#!/usr/bin/env python3
"""Screenshot of the ``mowerwatch compare`` layout in the real Rerun viewer, headless.

Simulates a front lift (20 s, seed 5), compares variant A (built-in settings) with B
(threshold_scale 5) on odometry_kf and pitch_current_static into a recording, opens it in
the venv's ``rerun`` viewer on a virtual X display (Xvfb) rendered by Mesa's software
Vulkan driver (lavapipe), and lets the viewer write its own screenshot
(``rerun --screenshot-to``; grabbing the X screen gives black with lavapipe).

Needs (Debian): ``apt-get install xvfb mesa-vulkan-drivers``. ::

    python scripts/screenshot_compare.py [--out docs/compare-layout.png]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LAVAPIPE = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """End a process this script started (its own group), then wait for it."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "compare-layout.png")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds for the viewer")
    ap.add_argument("--display", default=":87")
    ap.add_argument("--size", default="1600x1000", help="window size, logical points")
    args = ap.parse_args()
    if shutil.which("Xvfb") is None:
        print("ERROR: Xvfb not found (apt-get install xvfb mesa-vulkan-drivers)", file=sys.stderr)
        return 2
    bindir = Path(sys.executable).parent
    viewer = bindir / "rerun"
    mw = bindir / "mowerwatch"
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        log, rrd = work / "lift_front_driving.bag", work / "compare.rrd"
        subprocess.run(
            [mw, "simulate", "lift_front_driving", "--duration", "20", "--seed", "5",
             "--out", log],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
        dets = "detectors=odometry_kf+pitch_current_static"
        over = "odometry_kf.threshold_scale=5,pitch_current_static.threshold_scale=5"
        subprocess.run(
            [mw, "compare", log, "--variant", f"A=default,{dets}",
             "--variant", f"B=default,{dets},{over}", "--save", rrd],
            check=True, stdout=subprocess.DEVNULL,
        )  # fmt: skip
        env = dict(os.environ, DISPLAY=args.display, WGPU_BACKEND="vulkan")
        if LAVAPIPE.exists():
            env["VK_ICD_FILENAMES"] = str(LAVAPIPE)
        xvfb = subprocess.Popen(
            ["Xvfb", args.display, "-screen", "0", f"{args.size}x24", "-nolisten", "tcp"],
            start_new_session=True,
        )
        try:
            time.sleep(1.0)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            view = subprocess.run(
                [viewer, "--port", "9893", "--window-size", args.size,
                 "--screenshot-to", str(args.out.resolve()), str(rrd)],
                env=dict(env, XDG_RUNTIME_DIR=tmp), timeout=args.timeout,
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            )  # fmt: skip
            if view.returncode != 0 or not args.out.exists():
                tail = view.stderr.decode(errors="replace").strip().splitlines()[-1:]
                print(f"ERROR: the viewer failed ({view.returncode}): {tail}", file=sys.stderr)
                return 2
        finally:
            _stop(xvfb)
    if shutil.which("convert"):  # the viewer writes at 2 px per point: halve it
        subprocess.run(["convert", args.out, "-resize", "50%", "-strip", args.out], check=True)
    print(f"screenshot written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
