# Simulated force cantilever (piezo_force_control `cantilever` node and `piezo-force simulate`).
# SI units. The paper's identified values (Rakotondrabe, Haddab, Lutz, Section III):
#   alpha_o 502e-9 m/V, alpha_e 64e-9 m/V (0.1 Hz sine), sp 1.931e-3 m/N, a 4.722e-8 s^2, b 1.304e-5 s.
# Optional blocks (enabled: false) are effects real rigs have and the paper's model lacks.
cantilever:
  ros__parameters:
    # --- node ---
    clock_mode: lockstep  # lockstep (sim time, owns /clock) | wall
    lockstep_timeout: 1.0  # wall time to wait for the voltage of a step before stepping anyway [s]
    start_timeout: 10.0  # wall time to wait for a matched voltage publisher before starting [s]
    start_subscribers: 1  # lockstep: subscribers the force publisher must see before the first sample
    duration: 0.0  # simulated time after which the node stops (0: never) [s]
    frame_id: force_cantilever_tip  # frame_id of the force messages
    lockstep_inputs: [voltage]  # topics awaited each step: voltage, and finger when the finger is simulated
    max_force: 0.05  # the plant's own guard: beyond this measured force the amplifier applies 0 V instead of the commanded voltage [N]
    # --- plant ---
    sample_rate: 10000.0  # plant and sensor sample rate (ZOH voltage) [Hz]
    seed: 0  # seed of the sensor noise (same seed, same samples)
    delay:  # input transport delay
      enabled: false  # switch the delay block on (input transport delay)
      time: 0.0005  # delay, rounded to whole sample periods [s]
    amplifier:  # amplifier bandwidth and slew rate
      enabled: false  # switch the amplifier block on (amplifier bandwidth and slew rate)
      voltage_min: -100.0  # lowest output voltage (always applied) [V]
      voltage_max: 100.0  # highest output voltage (always applied) [V]
      bandwidth: 2000.0  # first-order -3 dB bandwidth [Hz]
      slew_rate: 100000.0  # largest output rate of change [V/s]
    hysteresis:  # rate-independent hysteresis (Bouc-Wen or Prandtl-Ishlinskii)
      enabled: true  # switch the hysteresis block on (rate-independent hysteresis (Bouc-Wen or Prandtl-Ishlinskii))
      law: bouc_wen  # the hysteresis operator: bouc_wen or prandtl_ishlinskii (a weighted sum of play operators)
      alpha: 0.24378013  # Bouc-Wen alpha: initial dh/dU after a reversal
      beta: 0.02  # Bouc-Wen beta (saturation) [1/V]
      gamma: 0.01  # Bouc-Wen gamma (asymmetry of the saturation) [1/V]
      play_thresholds: [3.125, 9.375, 15.625, 21.875, 28.125, 34.375, 40.625, 46.875]  # Prandtl-Ishlinskii: threshold r_i of each play operator [V]
      play_weights: [0.01602, 0.0394, 0.06983, 0.05638, 0.03433, 0.03026, 0.00212, 0.05007]  # Prandtl-Ishlinskii: weight w_i of each play operator, h = sum w_i (U - F_ri[U])
    creep:  # linear creep operator
      enabled: true  # switch the creep block on (linear creep operator)
      gains: [1.0e-08, 1.5e-08]  # static gain k_i of each creep term [m/V]
      time_constants: [2.0, 20.0]  # time constant tau_i of each term [s]
    thermal_drift:  # slow drift of the piezo gain
      enabled: false  # switch the thermal_drift block on (slow drift of the piezo gain)
      amplitude: 0.03  # relative gain change at thermal equilibrium
      time_constant: 30.0  # warm-up time constant [s]
      drive: time  # what heats the actuator: time (a warm-up from power-on) or voltage (self-heating by the drive)
      reference_voltage: 30.0  # drive: voltage; the voltage whose equilibrium temperature gives the gain change amplitude [V]
    dynamics:  # cantilever D(s), sp, dp
      a: 4.722e-08  # inertial parameter of D(s) = 1/(a s^2 + b s + 1) [s^2]
      b: 1.304e-05  # viscous parameter of D(s) [s]
      sp: 0.001931  # elastic constant: tip deflection per tip force [m/N]
      dp: 5.9438611e-07  # anhysteretic piezo gain (slope of psi with hysteresis off) [m/V]
    second_mode:  # second bending mode
      enabled: false  # switch the second_mode block on (second bending mode)
      frequency: 4600.0  # natural frequency of the second mode [Hz]
      damping: 0.02  # damping ratio zeta of the second mode
      weight: 0.05  # share w of the static deflection in the mode
    object:  # micro-object in contact
      preset: flexible  # none | soft | flexible | rigid | custom (custom uses stiffness/damping/mass)
      stiffness: 4000.0  # ke of a custom object [N/m]
      damping: 0.2  # ce of a custom object [N s/m]
      mass: 1.0e-06  # effective mass me of a custom object [kg]
      gap: 0.0  # distance from the tip at rest to the object surface (0: touching) [m]
    contact_nonlinearity:  # nonlinear contact stiffness
      enabled: false  # switch the contact_nonlinearity block on (nonlinear contact stiffness)
      exponent: 1.5  # power law of the elastic force (1: linear)
      reference_compression: 2.0e-06  # compression at which the stiffness equals ke [m]
    force_sensor:  # force sensor
      noise_std: 2.0e-06  # standard deviation of white noise [N]
      resolution: 1.0e-07  # quantization step (0: none) [N]
      bandwidth: 2000.0  # first-order bandwidth (with sensor_dynamics on) [Hz]
      offset_drift: 0.0  # offset drift rate (with sensor_dynamics on) [N/s]
    deflection_sensor:  # deflection sensor
      noise_std: 5.0e-09  # standard deviation of white noise [m]
      resolution: 1.0e-09  # quantization step (0: none) [m]
      bandwidth: 5000.0  # first-order bandwidth (with sensor_dynamics on) [Hz]
      offset_drift: 0.0  # offset drift rate (with sensor_dynamics on) [m/s]
    sensor_dynamics:  # sensor filtering and offset drift
      enabled: false  # switch the sensor_dynamics block on (sensor filtering and offset drift)
    acquisition:  # latency of the sensors' acquisition
      latency: 0.0  # the sensors sample the signal this long before t_k (below one period) [s]
