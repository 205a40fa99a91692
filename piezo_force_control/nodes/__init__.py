"""Thin rclpy adapters: parameters in, a core call, messages out.

Only this subpackage imports rclpy. :mod:`._ros` holds what every node shares
(parameter declaration and validation, the executor main loop, graph waits).
"""
