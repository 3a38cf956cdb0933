"""confirm: tell the calculation node that the suggested path is done (the thesis pressed Enter).

The confirm names the path (the one on guide/scan_path, or the id given), so a repeated press
cannot complete the path suggested after it."""
from __future__ import annotations

import argparse
import sys

import rospy

from freehand_us_guide.msg import ScanPath as ScanPathMsg
from freehand_us_guide.srv import ConfirmPath


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="confirm", description=__doc__.splitlines()[0])
    parser.add_argument("path_id", nargs="?", type=int, help="the path scanned (default: the suggested one)")
    args = parser.parse_args(rospy.myargv(sys.argv if argv is None else argv)[1:])
    rospy.init_node("confirm", anonymous=True)
    service = "guide/confirm_path"
    try:
        path_id = args.path_id
        if path_id is None:
            path_id = rospy.wait_for_message("guide/scan_path", ScanPathMsg, timeout=5.0).id
        rospy.wait_for_service(service, timeout=5.0)
        response = rospy.ServiceProxy(service, ConfirmPath)(path_id=path_id)
    except (rospy.ROSException, rospy.ServiceException) as error:
        print(f"confirm: {service} is not available: {error}", file=sys.stderr)
        return 1
    print(response.message)
    return 0 if response.success else 1
