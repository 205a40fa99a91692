"""Thin rclpy adapters: parameters in, a core call, messages out.

With :mod:`piezo_force_control.bringup` above it, the only subpackage that imports rclpy.
What every node shares is split by concern: :mod:`._params` (parameter declaration and
validation), :mod:`._running` (the executor main loop, stop, diagnostics, graph waits) and
:mod:`._wire` (the data QoS and the serialized-message hot path).
"""
