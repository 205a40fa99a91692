# The gripper's experiment script (piezo-force bringup, piezo-force demo): applied after
# each node's own params file (cantilever.yaml, finger.yaml, controller.yaml). SI units.
cantilever:
  ros__parameters:
    lockstep_inputs: [voltage, finger]  # the cantilever waits for the finger's psi_f each step
    paired_finger:  # the finger's tip simulated here, with the object (bringup sets a, b, sp from the finger's dynamics)
      enabled: true
    object:
      gap: 1.0e-05  # the object is 10 um from the force cantilever's tip at rest [m]
controller:
  ros__parameters:
    grasp:  # the grasp sequence (piezo_force_control/control/grasp.py), run by the controller node
      enabled: true
      force_setpoint: 0.008  # Fig. 15: 8 mN [N]
      max_force: 0.015  # any measured force above aborts to the safe state [N]
      contact_threshold: 5.0e-05  # [N]
      contact_samples: 3
      touch_force: 0.0002  # after the contact, press on to this force (the matcher measures soft objects on it) [N]
      open_position: 0.0  # [m]
      approach_speed: 0.00025  # [m/s]
      approach_travel: 3.0e-05  # no contact within this travel aborts [m]
      start_delay: 0.005  # [s]
      settle_time: 0.02  # [s]
      regulate_time: 0.06  # the step response window [s]
      hold_time: 0.04  # [s]
      lost_time: 0.002  # [s]
      analysis:  # Fig. 16: a multisine around the set-point
        frequencies: [5.0, 10.0, 20.0, 40.0, 80.0, 160.0, 320.0, 640.0]  # [Hz]
        amplitude: 0.0004  # per sine [N]
        duration: 0.4  # whole periods of every frequency [s]
        run_in: 0.1  # [s]
      release_time: 0.01  # [s]
      open_speed: 0.002  # [m/s]
      open_settle: 0.01  # [s]
      match:  # the controller matched to the object at the squeeze (control/object_matching.py)
        enabled: true  # false: the paper's fixed design (Eq. 17) throughout
        probe_fraction: 0.25  # the fixed design squeezes to this share of the set-point first
finger:
  ros__parameters:
    lockstep_inputs: [force, position, position_reference, force_reference]
