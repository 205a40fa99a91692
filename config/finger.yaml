# The gripper's finger (piezo_force_control `finger` node): the second piezo cantilever,
# position-controlled, pushing the object against the force cantilever. SI units.
# Its piezo is modelled like the force cantilever's (the paper's identified values); its
# noise has its own seed. The finger's tip is simulated together with the force
# cantilever and the object (one mechanical system: the cantilever's paired_finger.*,
# which `piezo-force bringup` and the demo set from this file's dynamics.a, b, sp; see
# piezo_force_control/sim/gripper.py): this node runs the finger's piezo (its static
# deflection psi_f goes out on finger/actuation), its position sensor and its loop.
finger:
  ros__parameters:
    # --- node ---
    clock_mode: lockstep  # lockstep (answer every force sample, sim time) | wall
    lockstep_timeout: 1.0  # wall time to wait for the position reference of a sample [s]
    lockstep_inputs: [force, position]  # awaited each step (+ position_reference, force_reference with the grasp sequence)
    reference: 0.0  # position reference until finger/position_reference publishes one [m]
    start_subscribers: 1  # matched finger/actuation subscribers awaited before the first answer (2 with a recorder)
    duration: 0.0  # simulated time after which the node stops (0: never) [s]
    # --- position loop (piezo_force_control/control/position_loop.py) ---
    position_loop:
      crossover: 100.0  # ki alpha_o / (2 pi): 7.3x below the 732 Hz resonance [Hz]
      alpha_o: 5.02e-07  # nominal piezo gain: feedforward r/alpha_o, integral gain [m/V]
      model:
        a: 4.722e-08  # nominal D(s) inertial parameter: notch at 1/(2 pi sqrt(a)) [s^2]
        b: 1.304e-05  # nominal D(s) viscous parameter [s]
      notch_damping: 0.7  # damping the notch gives the resonance
      notch: true  # false: plain integral action (crossover below ~14 Hz then)
      feedforward: true  # feedforward r/alpha_o
      antiwindup: true  # no integration while clamped and pushing further
      voltage_min: -100.0  # [V]
      voltage_max: 100.0  # [V]
    # --- the finger's piezo cantilever (same blocks as config/cantilever.yaml) ---
    sample_rate: 10000.0  # must equal the force cantilever's [Hz]
    seed: 1  # noise seed (not the cantilever's: independent sensor noise)
    delay:
      enabled: false
      time: 0.0005  # [s]
    amplifier:
      enabled: false
      voltage_min: -100.0  # [V]
      voltage_max: 100.0  # [V]
      bandwidth: 2000.0  # [Hz]
      slew_rate: 100000.0  # [V/s]
    hysteresis:
      enabled: true
      law: bouc_wen
      alpha: 0.24378013
      beta: 0.02  # [1/V]
      gamma: 0.01  # [1/V]
      play_thresholds: [3.125, 9.375, 15.625, 21.875, 28.125, 34.375, 40.625, 46.875]  # [V]
      play_weights: [0.01602, 0.0394, 0.06983, 0.05638, 0.03433, 0.03026, 0.00212, 0.05007]
    creep:
      enabled: true
      gains: [1.0e-08, 1.5e-08]  # [m/V]
      time_constants: [2.0, 20.0]  # [s]
    thermal_drift:
      enabled: false
      amplitude: 0.03
      time_constant: 30.0  # [s]
      drive: time
      reference_voltage: 30.0  # [V]
    dynamics:
      a: 4.722e-08  # [s^2]
      b: 1.304e-05  # [s]
      sp: 0.001931  # [m/N]
      dp: 5.9438611e-07  # [m/V]
    second_mode:
      enabled: false
      frequency: 4600.0  # [Hz]
      damping: 0.02
      weight: 0.05
    contact_nonlinearity:
      enabled: false
      exponent: 1.5
      reference_compression: 2.0e-06  # [m]
    force_sensor:
      noise_std: 0.0  # the finger has no force sensor [N]
      resolution: 0.0  # [N]
      bandwidth: 2000.0  # [Hz]
      offset_drift: 0.0  # [N/s]
    deflection_sensor:  # the finger's position sensor
      noise_std: 5.0e-09  # [m]
      resolution: 1.0e-09  # [m]
      bandwidth: 5000.0  # [Hz]
      offset_drift: 0.0  # [m/s]
    sensor_dynamics:
      enabled: false
