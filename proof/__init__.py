"""Independent proof of the mismatch tool (issue 13).

- :mod:`proof.reference_device`: a piezoelectric force cantilever written from the paper and
  the literature, importing nothing from ``piezo_force_control`` (numpy/scipy only), with
  other laws than the package's simulator where real devices differ;
- :mod:`proof.recordings`: the paper's identification experiments and test recordings of
  that device, written as rosbag2 bags by an independent writer (``rosbags``);
- :mod:`proof.user_path`: the user's path (calibration bag -> ``piezo-force identify`` ->
  ``piezo-force diagnose`` on a different recording) over seeded cases, with the
  confusion table of the concealed effect against the effect named first.
"""
