"""
The k4_formation contract: topic names, QoS profiles and numpy <-> message conversions.

Every topic string, frame name and QoS choice of the system is spelled here and nowhere else.
Only common_interfaces messages are used (no custom .msg is compiled):

==========================  ===============================  ==============================
topic                       type                             content
==========================  ===============================  ==============================
/agent_<i>/measurements     geometry_msgs/PoseArray          the 3 neighbours' positions
                                                             relative to agent i, in its
                                                             body frame ``agent_<i>``
/agent_<i>/cmd_vel          geometry_msgs/TwistStamped       agent i's velocity [m/s; body]
/formation/virtual_z        geometry_msgs/PointStamped       p_4z in point.z [m]
/formation/state            std_msgs/Float64MultiArray       ground truth, monitoring only
/formation/summary          std_msgs/String                  final summary (JSON), latched
/formation/markers          visualization_msgs/MarkerArray   RViz view, world frame
==========================  ===============================  ==============================

Every stamped message carries the *simulated* time of the step it belongs to:
``stamp = step * dt`` in integer nanoseconds, so ``step = stamp_ns // dt_ns`` exactly and
lockstep pairing compares integers.
"""
