"""Grasp planner: candidates, Eq. 1 selection, reachability, handover pose, trajectories.

Conventions, used by every module here and by ``shared.wire.planner``:

- **World** = the robot base frame: the Panda's base at the origin, z up, metres, radians.
- **Grasp pose** ``T_world_grasp`` (4, 4): origin at the centre of the closing region between the
  finger pads (the Panda's ``panda_hand_tcp`` frame, 0.1034 m in front of the hand flange), z the
  approach direction (palm -> fingertips), y the closing direction, x = y × z; with ``width_m`` the
  opening to command. A grasp turned 180 degrees about z is the same grasp.
- **Pre-grasp**: the grasp pose moved ``pregrasp_offset_m`` (default :data:`shared.robot.PREGRASP_OFFSET_M`)
  back along -z.
- **Table**: the plane ``normal · p = offset_m`` (default z = 0, the robot standing on it); free space
  is on the normal's side. Normals of the object cloud are oriented toward the camera.
- **Eq. 1**: ``J = w_heat*s_heat + w_dist*(1 - d_human) + w_feas*(1 - q)``, lowest is best
  (:mod:`.selection`); ``q`` is grasp quality x feasibility, joint configurations are ``q_*``.
- **Joints**: ``panda_joint1..7`` (fingers locked; names and ready pose in :mod:`shared.robot`);
  limits from the URDF of example-robot-data, acceleration limits from the Franka datasheet
  (:mod:`.kinematics`).
- **Hand**: :data:`shared.robot.FRANKA_HAND` (the kernel's robot model).

Modules: :mod:`.gripper` (hand boxes), :mod:`.cloud` (voxels, FPS, z-buffer), :mod:`.frames`
(the sampler's settings, inputs and candidate types), :mod:`.antipodal` (edge candidates and the
hand tests), :mod:`.topdown` (top-down candidates on thin parts lying flat), :mod:`.rim` (candidates
on thin walls), :mod:`.scorers` (quality: analytic default, plug-in slot), :mod:`.selection` (Eq. 1,
NMS), :mod:`.kinematics` (pinocchio FK/IK), :mod:`.planning` (``plan_grasps`` on a ``GraspQuery``
with a ``PlannerConfig``), :mod:`.handover`, :mod:`.trajectory` (toppra), :mod:`.checks` (coded input
errors), :mod:`.synthetic` (primitive clouds), :mod:`.bench`, :mod:`.service`.
"""
