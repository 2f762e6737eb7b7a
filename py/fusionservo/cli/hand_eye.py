"""``fusionservo calibrate-hand-eye``: the eye-in-hand camera mount from recorded pose pairs."""

from __future__ import annotations

import argparse
import json

#: What ``--method`` takes: one of OpenCV's solvers, or ``all`` of them side by side.
METHOD_CHOICES = ("tsai", "park", "horaud", "andreff", "daniilidis", "all")
#: Version of the JSON the command writes.
FORMAT_VERSION = 1


def _calibrate(args: argparse.Namespace) -> int:
    from .._io import write_json_atomic
    from ..calibration.hand_eye import METHODS, calibrate, load_pairs

    if not args.out.endswith(".json"):
        raise ValueError(f"--out must be a .json file, got {args.out}")
    b_T_e, c_T_t, reference = load_pairs(args.pairs)
    methods = METHODS if args.method == "all" else (args.method,)
    result = calibrate(b_T_e, c_T_t, methods, reference)
    summary = {"format_version": FORMAT_VERSION, "pairs_file": args.pairs, "frames": "e_T_c maps camera coordinates to "
               "flange coordinates (the simulator's flangeTcamera, LoopSettings.ur5_hand_eye); metres", **result}
    write_json_atomic(args.out, summary)
    rows = {m: {"rms_ax_xb_mm": round(r["residuals"]["ax_xb"]["rms_translation_mm"], 4),
                "rms_ax_xb_deg": round(r["residuals"]["ax_xb"]["rms_rotation_deg"], 4),
                **({"error_mm": round(r["error_vs_reference"]["translation_mm"], 4),
                    "error_deg": round(r["error_vs_reference"]["rotation_deg"], 4)} if "error_vs_reference" in r else {})}
            for m, r in result["methods"].items()}
    print(json.dumps({"out": args.out, "pairs": result["pairs"], "best": result["best"], "e_T_c": result["e_T_c"],
                      "methods": rows}, indent=2))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds ``calibrate-hand-eye``."""
    he = subparsers.add_parser("calibrate-hand-eye",
                               help="the eye-in-hand camera mount e_T_c from (flange pose, target pose) pairs, "
                                    "with OpenCV's calibrateHandEye solvers side by side and their AX = XB residuals")
    he.add_argument("--pairs", required=True,
                    help="pairs file: .npz with b_T_e and c_T_t (N×4×4 each: flange→base, target→camera; metres), or "
                         ".json with the same keys as nested lists; optional e_T_c_reference (4×4) to compare with")
    he.add_argument("--method", choices=METHOD_CHOICES, default="all", help="OpenCV's solver, or all five (default all)")
    he.add_argument("--out", required=True, help="result JSON: each method's e_T_c, residuals (mm, degrees) and the best")
    he.set_defaults(func=_calibrate)
