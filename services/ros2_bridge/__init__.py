"""The ROS 2 role (``python -m services.ros2_bridge``, extra ``ros2``): aft-handover as a ROS 2 node
over rmw_zenoh, with no ROS install: camera topics in, grasp and handover poses, the object cloud
with its human-grasp heat, gripper markers, the trajectory and the bridge's events out.

Imports only ``shared/``; ``up`` starts it when ``AFT_ROS2_ENABLED=1`` (or ``up --ros2``)."""
