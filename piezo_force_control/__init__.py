"""piezo_force_control: simulation, identification and H-infinity force control of a
piezoelectric microgripper cantilever (Rakotondrabe, Haddab & Lutz).

The subpackages hold the core numerics, none of which imports rclpy:

- :mod:`piezo_force_control.physics`  the plant, a composition of named physics blocks;
- :mod:`piezo_force_control.control`  H-infinity synthesis, reduction, discretization;
- :mod:`piezo_force_control.ident`    the paper's identification experiments;
- :mod:`piezo_force_control.diagnose` mismatch diagnosis between model and recording;
- :mod:`piezo_force_control.bag`      rosbag2/MCAP reading and writing;
- :mod:`piezo_force_control.sim`      in-process open- and closed-loop simulation.

:mod:`piezo_force_control.nodes` holds the thin rclpy adapters and
:mod:`piezo_force_control.cli` the ``piezo-force`` command.
"""

import os as _os

# The matrices here are tiny (2-5 states): OpenBLAS's threads make them 10-1000x slower
# on a loaded 2-core machine (scipy expm 5x5: 13.8 ms threaded, 0.013 ms single). Set
# before numpy loads; an explicit setting by the user wins.
_os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

__version__ = '0.1.0'
