"""Identification of the cantilever's parameters from recordings (Section III; no rclpy)."""
from .quadrilateral import QuadrilateralFit, quadrilateral_slopes, split_branches

__all__ = ['QuadrilateralFit', 'quadrilateral_slopes', 'split_branches']
