"""The lab's parts apart from the arm: wrist force-torque sensors (and, to come, cameras and the
lab setup file), one small interface per kind and one module per backend.

Above :mod:`dkmp.robot` (a sensor feeds a robot's wrench) and below :mod:`dkmp.sim`.  Vendor
libraries are imported only inside the backend that needs them.
"""
