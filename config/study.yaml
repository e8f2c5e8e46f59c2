# Named ILC settings of `./bee study --setting NAME` (bee_experiments.study): overrides of config/ilc.yaml's
# group "ilc" (bee_ilc.ilc.IlcParams, validated as the ILC server validates them). A setting given on the
# command line as NAME:KEY=VALUE,KEY=VALUE needs no entry here.
study:
  settings:
    # The stack's ILC: config/ilc.yaml as it is (Gauss-Newton step, F through the closed loop, divergence guard).
    ours: {}
    # The paper's ILC: the gradient step of eq. 57 with the open-loop F of eq. 60-62, no divergence guard (the
    # paper discarded deteriorated flights by hand), default delta_scale (kappa_i = kappa_gain / lambda_max /
    # scale_i^2). kappa_gain: its own tuned step, picked by result from flown campaigns (kappa_gain 0.5, 1.0, 1.5,
    # 1.9 = the schema's bound; default robot and family robots 1, 7; 12 iterations each): 0.5 had the lowest
    # |delta| over the last 4 iterations (5.34 against 5.36 / 5.40 / 5.44; none perched, X max 5.1-5.9 cm at
    # every kappa: the differences are within flight-to-flight noise). README "Studies", docs/ilc.md.
    paper:
      step_method: gradient
      closed_loop: false
      kappa_gain: 0.5
      guard: false
