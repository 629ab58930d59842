"""``dkmp cameras``: the cameras connected to this computer, by backend (RealSense, ZED).

One line per camera (``backend serial``), and for a backend whose SDK cannot be used here the
reason in one line; ``--json`` prints the same as JSON.  Nothing is opened or started.
"""

from __future__ import annotations

import argparse
import json


def find_cameras() -> dict[str, dict]:
    """``{"realsense": {"serials": [...]} or {"error": "..."}, "zed": ...}``."""
    from dkmp.hardware.camera import CameraError

    found: dict[str, dict] = {}
    try:
        from dkmp.hardware.realsense import _sdk as realsense_sdk

        rs = realsense_sdk()
        found["realsense"] = {
            "serials": [
                d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()
            ]
        }
    except (CameraError, RuntimeError) as exc:
        found["realsense"] = {"error": str(exc)}
    try:
        from dkmp.hardware.zed import list_zed_serials

        found["zed"] = {"serials": list_zed_serials()}
    except (CameraError, RuntimeError) as exc:
        found["zed"] = {"error": str(exc)}
    return found


def cmd_cameras(args: argparse.Namespace) -> int:
    found = find_cameras()
    if args.json:
        print(json.dumps(found, indent=2))
        return 0
    for backend, result in found.items():
        if "error" in result:
            print(f"{backend}: not usable here: {result['error']}")
        elif not result["serials"]:
            print(f"{backend}: none connected")
        else:
            for serial in result["serials"]:
                print(f"{backend} {serial}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``cameras`` subcommand to ``subparsers`` and return its parser."""
    p = subparsers.add_parser(
        "cameras",
        help="list the cameras connected (RealSense, ZED)",
        description="List the cameras connected to this computer, by backend, without opening "
        "them: RealSense through pyrealsense2 (pip install 'dkmp[realsense]'), ZED through the "
        "ZED SDK's pyzed (not on PyPI). A backend whose SDK is missing says so.",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of lines")
    p.set_defaults(func=cmd_cameras)
    return p
