# The quadrotor study of the paper, Section IV: "Hierarchical Control via
# Approximate Simulation and Feedback Linearization".
#
# Run it:   hierflat run paper_quadrotor            (figures, JSON and report.md)
# or:       from hierflat.scenario import load_scenarios
#           res = load_scenarios("paper_quadrotor")["two_level"].build().run()
#
# Every value below is typed from the paper; where the paper leaves a choice
# open, the comment says what hierflat does.  `defaults` is merged into each
# scenario; a scenario overrides any field.

description: >-
  The paper's two quadrotor scenarios (Section IV-A two-level, Section IV-B
  three-level), on the full model (13) with the design on the small-yaw model.

defaults:
  # The plant: the quadrotor of eq. (13), full yaw dependence.  States
  # [x, y, z, phi, theta, psi, x_dot, y_dot, z_dot, phi_dot, theta_dot, psi_dot]
  # with psi = roll, theta = pitch, phi = yaw (Fig. 3).
  model: quadrotor.full
  # "For our numerical tests, L = 3" (Section IV); gravity 9.81.
  model_params: {L: 3.0, g: 9.81}
  # The design model: the small-yaw simplification Σ̃0 of Section IV (same L, g).
  design_model: quadrotor.simplified
  # Σ̃0 is DFL after prolonging the thrust twice: x13 = w1, x14 = w1_dot,
  # new input w1_ddot (Section IV).  Relative degrees [4, 4, 4, 2].
  prolong: {w1: 2}
  # The abstraction Σ2 (ż = v, eq. 11) covers x, y, z; the yaw phi is left
  # to its own PD loop (Section IV).
  outputs: [x, y, z]
  # The yaw PD: w4 = phi_d'' - k_phi1 (phi' - phi_d') - k_phi2 (phi - phi_d)
  # with [k_phi2, k_phi1] = [2, 1] and phi_d = 0 (Sections IV-A, IV-B);
  # gains are listed constant term first.
  auxiliary:
    phi: {gains: [2, 1], reference: 0.0}
  # The actual initial state x_e(t0) of Section IV-A (14 components: the 12
  # states, then the compensator states w1, w1_dot).
  x0: [1.5, 2.5, 3.5, 0, 0.02, 0, 0.01, 0.01, 0.03, 0, 0, 0.1, 10, 0.1]
  # t0 = 0 s, tf = 20 s (Section IV-B).
  t_span: [0.0, 20.0]
  # "We plan z(t) to be a straight line from z(t0) to z(tf)": z(t0) = [1 2 3],
  # z(tf) = [5 7 8], so v = [0.2 0.25 0.25] (Section IV).  t0, tf default to t_span.
  plan:
    kind: straight_line
    z0: [1, 2, 3]
    zf: [5, 7, 8]
  # R: each scenario below uses the R the paper prints with its K_b (the
  # paper's design).  The paper does not say how it found R: eq. (6) gives an
  # R that depends on M, which it does not state (any printed R inside the
  # range eq. (6) produces over the valid M is consistent with some M; the
  # study `hierflat reproduce quadrotor` computes that range).  Set
  # R: min_gamma for eq. (6) with the γ-minimising M (hierflat's own design),
  # or R: zero_lag for no steady lag behind a moving plan.
  # No measurement noise in the nominal runs; see `noise` in hierflat.scenario
  # for the robustness sweeps of Section IV-B (constant, uniform, gaussian).
  noise: null
  # Integration: hierflat's compiled engine (Tsitouras 5(4) by default) when possible
  # ("auto"), with the tolerances of hierflat.simulate.
  solver: {method: auto, rtol: 1.0e-8, atol: 1.0e-10, t_eval: null}

scenarios:
  # Section IV-A, Fig. 4: two-level hierarchy (Fig. 1), λ = 3, R = 119.868 and
  # K = diag(K_b, K_b, K_b) with K_b = 10^3 × [-3.129, -1.678, -0.3294, -0.025].
  two_level:
    description: "Section IV-A (Fig. 4): two-level hierarchy, λ = 3, the paper's K_b."
    architecture: two-level
    decay: 3.0
    K:
      per_chain: [-3.129, -1.678, -0.3294, -0.025]
      scale: 1.0e+3
    # "R = 119.868 I3, Q = 0_3" (Section IV-A).
    R: 119.868

  # Section IV-B, Fig. 5: three-level hierarchy (Fig. 2), λ = 10,
  # K_b = 10^5 × [-2.13, -0.41, -0.0281, -0.0007], tracking gains of eq. (12)
  # [k_i4 k_i3 k_i2 k_i1] = [40 70 50 12] (constant term first), and the flat
  # reference system started at ξ_d(t0) = T(x(t0)) of the paper's *desired*
  # x(t0), so the tracking loop absorbs the initial error.
  three_level:
    description: "Section IV-B (Fig. 5): three-level hierarchy, λ = 10, the paper's K_b and u^F gains."
    architecture: three-level
    decay: 10.0
    K:
      per_chain: [-2.13, -0.41, -0.0281, -0.0007]
      scale: 1.0e+5
    # "R = 2.88 × 10^3 I3, Q = 0_3" (Section IV-B).
    R: 2880.0
    tracking_gains: [40, 70, 50, 12]
    xi_d0:
      # x(t0) of Section IV (the desired initial state, 14 components).
      T_of: [1, 2, 3, 0, 0.02, 0.1, 0.1, 0.1, 0.3, 0.1, 0.1, 0.1, 1, 0.1]
