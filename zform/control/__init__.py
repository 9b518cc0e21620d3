"""zform.control: what runs on the agent side between the planner and the vehicle.

- :mod:`zform.control.estimator`: velocity and acceleration from differentiated mocap poses.
- :mod:`zform.control.se3`: the SE(3) geometric position controller with flatness feed-forward.
"""
