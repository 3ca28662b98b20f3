# Identifier node (servo_ident.nodes.identifier): on-line ARX identification.
#   ros2 run servo_ident identifier --ros-args --params-file config/identifier.yaml
# The paper's setting: ARX order 3, AWRLS (adaptive directional forgetting, estimators.md
# section 4). Doubles need a decimal point in YAML (1.0, not 1). `ros2 param describe
# /identifier <name>` explains each parameter and its range.
identifier:
  ros__parameters:
    # --- model structure (a change at run time re-initialises the estimator) -------------
    order: 3                  # ARX order n: na = nb = n unless na / nb are set [1, 20]
    na: 0                     # number of a coefficients; 0 = use order [0, 20]
    nb: 0                     # number of b coefficients; 0 = use order [0, 20]
    delay: 0                  # extra input delay d in samples, on top of b1 z^-1 [0, 100]
    # --- estimator ---------------------------------------------------------------------
    method: awrls             # rls | wrls | awrls | kalman | ngrad | window
    p0: 1.0e+6               # initial covariance P0 = p0 I, > 0 (1e3 .. 1e9 typical);
                              # the MIAC's opt-in trace_max gate (3e6) suits this p0;
                              # rls/wrls on y in metres (tiny per-sample changes on a
                              # 0.1 m offset) need p0 >= 1e8 or the prior biases the a's
    theta0: []                # initial [a1..a_na, b1..b_nb] (na + nb numbers); [] = zeros
    trace_max: 0.0            # bound on trace(P) (anti wind-up), 0 = off; not ngrad/window
                              # (bounds 2e6..1e7 were measured to make the MIAC's gains
                              # less steady; the MIAC gates on trace(P) instead)
    enabled: true             # false freezes adaptation; the node keeps predicting
    # method options (a change at run time applies at the next sample, estimate kept)
    lambda: 1.0               # rls: constant forgetting factor in (0, 1]
    lambda0: 0.99             # wrls: lambda_t = lambda0 lambda_{t-1} + (1 - lambda0)
    lambda_init: 0.95         # wrls: starting factor
    rho: 0.99                 # awrls: kappa = (1 + rho) ln(1 + xi); near 1
    adf_order: delayed        # awrls: delayed (the paper's eq. 6) | current (Kulhavy)
    adf_formula: book         # awrls: book (Bobal et al.'s listing) | kulhavy
    phi_min: 1.0e-8           # awrls: lower clamp of the directional factor phi [1e-8, 1]
    xi_min: 1.0e-12           # awrls: smallest xi = z' C z for a directional update
    Lam0: 0.001               # awrls: initial weighted error sum Lambda_0
    nu0: 1.0e-6               # awrls: initial memory length nu_0 [samples]
    q: 1.0e-6                 # kalman: random-walk variance per parameter and sample
    r2: 1.0                   # kalman: measurement noise variance, > 0
    gamma: 0.5                # ngrad: step size in (0, 2)
    bias: 1.0e-6              # ngrad: regularisation of the normalisation z' z
    window_length: 200        # window: samples in the least-squares window (>= na + nb)
    # --- health and order bank ---------------------------------------------------------
    whiteness_window: 500     # a-priori errors in the sliding whiteness / AIC window
    whiteness_lags: 25        # lags of the autocorrelation test (window > 4 lags)
    whiteness_threshold: 0.05 # largest fraction of lags outside the 99 % bounds = white
    excitation_memory: 1000   # memory (samples) of the weighted regressor information
    excitation_threshold: 0.0 # warn when its smallest eigenvalue is below; 0 = no verdict
    error_fast: 50            # memory (samples) of the recent a-priori error power ...
    error_slow: 2000          # ... and of the long-run one: error_trend = recent / long-run
    orders: []                # order bank, e.g. [1, 2, 3, 4]; [] = off
    # --- input streams -----------------------------------------------------------------
    u_joint: valve            # joint of u in /servo/applied_command ('' = first entry)
    u_field: position         # position | velocity | effort
    y_joint: piston           # joint of y in /servo/joint_states ('' = first entry)
    y_field: position         # position | velocity | effort
    sample_time: 0.016        # sample period of the stamps [s] (the plant's, 62.5 Hz); 0 = no gap
                              # detection
    buffer: 50                # reorder window in sample periods (how late a sample may be)
    # --- outputs and persistence -------------------------------------------------------
    diagnostics_period: 0.5   # seconds of sample time between /diagnostics messages
    state_file: ''            # JSON estimator state, restored at start-up; '' = off
    state_save_period: 10.0   # wall seconds between saves (0 = only at shutdown)
    publish_decimation: 1     # attached to the plant's compiled loop: /servo/ident/* for every
                              # n-th update (the MIAC there takes every estimate directly)
    record: ''                # rosbag2 directory of theta, lambda, error; '' = off
