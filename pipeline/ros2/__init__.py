"""ROS 2 over rmw_zenoh, without a ROS install (docs/ros2.md).

- :mod:`.typehash` -- REP 2011 type hashes (``RIHS01_...``) from .msg definitions;
- :mod:`.rmw` -- rmw_zenoh's keys, liveliness tokens, QoS strings and attachments (pure functions);
- :mod:`.node` -- a node on the graph: Zenoh session, tokens, publishers, subscriptions (CDR);
- :mod:`.results` -- the sink's results as ROS 2 topics (``csa6d run --ros2``);
- :mod:`.camera` -- live camera topics as the pipeline's source (``csa6d run ros2``).
"""
