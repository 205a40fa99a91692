# piezo_force_control: the force controller (node `controller`), SI units.
# Every name is declared in piezo_force_control/control/parameters.py (defaults, units,
# descriptions, checks); `piezo-force synthesize --params config/controller.yaml` shows
# what this file designs.
controller:
  ros__parameters:
    design: hinf              # hinf (synthesized below) | paper (Eq. 24 K) | pi
    # Nominal model, Eq. 18: G(s) = alpha_o/sp / (a s^2 + b s + 1)   (paper's values)
    model:
      alpha_o: 5.02e-07       # m/V   nominal piezo gain (Eq. 10)
      alpha_e: 6.4e-08        # m/V   gain uncertainty radius (Eq. 10)
      sp: 0.001931            # m/N   elastic constant
      a: 4.722e-08            # s^2
      b: 1.304e-05            # s
    # Weights. source: specs -> derived from specs.* below, robust over alpha_o +- alpha_e
    # (the paper's Eq. 23 misses 0.1 % / 10 ms slightly at the low-gain edge and on the
    # flexible object); source: explicit -> the lead-lags below (Eq. 23 as given).
    weights:
      source: specs
      w1_inv:                 # 1/W1 = gain (zero_time s + 1)/(pole_time s + 1)   Eq. 23
        gain: 0.001
        zero_time: 3.0        # s
        pole_time: 0.003      # s
      w1w2_inv:               # 1/(W1 W2) = gain (zero_time s + 1)/(pole_time s + 1)   Eq. 23
        gain: 0.01            # N/V
        zero_time: 0.1        # s
        pole_time: 0.001      # s
      effort: 0.0001          # N/V   control-effort weight rho (D12 rank; K roll-off)
    specs:                    # the paper's specifications (Section IV-B)
      response_time: 0.01     # s     5 % settling
      static_error: 0.001     # fraction
      rejection_cutoff: 160.0 # Hz
      rejection_dc_gain: 0.01 # N/V
      rejection_hf_gain: 1.0  # N/V
      design_margin: 1.1      # allowance for gamma > 1
    synthesis:
      time_limit: 10.0        # s     the synthesis worker is killed past this
      gamma_backoff: 0.02     # central controller at gamma_opt (1 + backoff)
    reduction:
      order: 3                # Eq. 24
      method: truncate        # balanced truncation | matchdc (balanced residualization)
      fast_pole_factor: 10.0  # residualize controller modes beyond 10 x Nyquist
    loop_rate: 10000.0        # Hz
    discretization:
      method: matched         # pole-zero matching | tustin (prewarped) | zoh
    voltage_min: -100.0       # V
    voltage_max: 100.0        # V
    reference_min: 0.0        # N
    max_force: 0.02           # N     references above are clamped (fragile objects)
    safe_voltage: 0.0         # V     while the force sensor is invalid
    antiwindup:
      enabled: true
      bandwidth: 100.0        # Hz
    pi:                       # design: pi
      gain_margin: 6.0        # dB at the resonance
      zero_ratio: 2.0         # PI zero / resonance frequency
