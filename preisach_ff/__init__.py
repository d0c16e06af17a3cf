"""Inversion-free Preisach feedforward hysteresis compensation for ROS 2."""

__version__ = '0.1.0'
