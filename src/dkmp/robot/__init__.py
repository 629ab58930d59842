"""The robot: Franka Panda kinematics (numpy) and a simulated Panda for MuJoCo scenes.

* :mod:`dkmp.robot.kinematics` (numpy only): modified-DH forward kinematics, geometric
  Jacobian, inverse kinematics and the datasheet limits (:data:`PANDA_LIMITS`).
* :mod:`dkmp.sim.panda` (needs MuJoCo): :func:`add_panda` adds the arm with a
  laparoscopic grasper and a wrist force-torque sensor to an ``MjSpec`` scene; :class:`SimPanda`
  is its Cartesian tip controller, wrist wrench and health check.

Importing :mod:`dkmp.robot` loads neither MuJoCo nor the simulator.
"""
