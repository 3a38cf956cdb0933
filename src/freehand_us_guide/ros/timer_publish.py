"""Publishing from rospy timers, which may still fire while the node closes its topics."""
from __future__ import annotations

from typing import Any, Callable

import rospy


def publish_unless_shutdown(publish: Callable[..., Any], *args: Any) -> bool:
    """Call ``publish(*args)``; False when it failed because the node is shutting down."""
    try:
        publish(*args)
    except rospy.ROSException:
        if rospy.is_shutdown():
            return False
        raise
    return True
