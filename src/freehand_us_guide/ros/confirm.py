"""confirm: tell the calculation node that the suggested path is done (the thesis pressed Enter)."""
from __future__ import annotations

import sys

import rospy
from std_srvs.srv import Trigger


def main(argv: list[str] | None = None) -> int:
    rospy.init_node("confirm", anonymous=True)
    service = "guide/confirm_path"
    try:
        rospy.wait_for_service(service, timeout=5.0)
        response = rospy.ServiceProxy(service, Trigger)()
    except (rospy.ROSException, rospy.ServiceException) as error:
        print(f"confirm: {service} is not available: {error}", file=sys.stderr)
        return 1
    print(response.message)
    return 0 if response.success else 1
