# The thesis's findings that `teleop-study reproduce` holds a simulated study against.
#
# Facts typed in from the thesis (chapter 4 and appendix B), each with its section and its figure or
# table. A finding names the protocol (study_protocols/<protocol>.yaml), the comparison of that
# protocol's `analysis:` block it is read from, and checks:
#   at_least / at_most: the mean of group a is >= / <= the mean of group b;
#   above / below:      the mean of a is > / < that of b and, with `test`, that test's p < p_max;
#   significant / not_significant: the test's p (pair a-b, or the omnibus test without a pair)
#                       is < p_max / >= p_max;
#   drift:              the shipped checkpoint moves the robot at zero input (max |f(x, 0)| over its
#                       stored verify states above 1e-6 rad/s), or not (`drifts: false`);
#   value:              a figure the thesis reports, shown beside the simulated one (not judged).
# `thesis` is what the thesis reports, as it reports it. p_max defaults to 0.05 (the thesis's
# threshold, p < 0.05). Means are over the comparison's unit (per trial or per participant).
findings:
  - id: s411_pick_place_order
    protocol: scl_vs_pca_cae
    section: "§4.1.1"
    source: "Fig. 4.2"
    claim: On pick and place, SCL is at least as successful as PCA, and PCA more than CAE.
    comparison: pick_place_success
    metric: success
    thesis: SCL above PCA (significant per participant); CAE poor on both tasks
    checks:
      - {kind: at_least, a: scl, b: pca}
      - {kind: above, a: pca, b: cae}
  - id: s411_table_cleaning_order
    protocol: scl_vs_pca_cae
    section: "§4.1.1"
    source: "Fig. 4.2"
    claim: On table cleaning, PCA and SCL are more successful than CAE.
    comparison: table_cleaning_success
    metric: success
    thesis: PCA worked well on table cleaning; CAE poor on both tasks
    checks:
      - {kind: above, a: pca, b: cae}
      - {kind: above, a: scl, b: cae}
  - id: s411_cae_drift
    protocol: scl_vs_pca_cae
    section: "§4.1.1"
    source: "§4.1.1, Results and Discussion"
    claim: CAE moves the robot at zero input (its bias terms); SCL and PCA do not.
    thesis: CAE trials showed "non-zero motion when no input was provided"
    checks:
      - {kind: drift, checkpoint: cae_table_cleaning.pt, drifts: true}
      - {kind: drift, checkpoint: cae_pick_place.pt, drifts: true}
      - {kind: drift, checkpoint: scl_pick_place.pt, drifts: false}
      - {kind: drift, checkpoint: pca_pick_place.pt, drifts: false}
  - id: s412_kruskal
    protocol: scl_vs_ms_pouring
    section: "§4.1.2"
    source: "Fig. 4.3"
    claim: The success rates of SCL, CAE and mode switching differ (Kruskal-Wallis).
    comparison: pouring_interfaces
    metric: success
    thesis: p < 0.05 by Kruskal-Wallis
    checks:
      - {kind: significant, test: kruskal}
  - id: s412_dunn
    protocol: scl_vs_ms_pouring
    section: "§4.1.2"
    source: "Fig. 4.3"
    claim: Dunn's test separates CAE from SCL and from MS, not SCL from MS.
    comparison: pouring_interfaces
    metric: success
    thesis: CAE differs from SCL and from MS; SCL vs MS not significant
    checks:
      - {kind: significant, test: dunn, a: scl, b: cae}
      - {kind: significant, test: dunn, a: cae, b: ms}
      - {kind: not_significant, test: dunn, a: scl, b: ms}
  - id: s412_ms_switches
    protocol: scl_vs_ms_pouring
    section: "§4.1.2"
    source: "§4.1.2 text"
    claim: Mode switches with the mode-switching interface on pouring.
    comparison: pouring_interfaces
    metric: mode_switches
    thesis: 17.55 ± 3.91 switches per trial
    checks:
      - {kind: value, a: ms}
  - id: s413_odd_maps_success
    protocol: odd_maps_pick_pour_place
    section: "§4.1.3"
    source: "Fig. 4.9"
    claim: NOAH, AE (Loss) and SCL are not significantly different in success.
    comparison: odd_maps
    metric: success
    thesis: no consensus on a best approach among the odd maps
    checks:
      - {kind: not_significant, test: kruskal}
  - id: s413_odd_maps_tlx
    protocol: odd_maps_pick_pour_place
    section: "§4.1.3"
    source: "Fig. 4.7"
    claim: NOAH, AE (Loss) and SCL are not significantly different in workload (NASA-TLX).
    comparison: odd_maps
    metric: nasa_tlx.weighted
    thesis: Dunn's test found no significant differences (p > 0.05)
    checks:
      - {kind: not_significant, test: kruskal}
  - id: s422_modes_success
    protocol: dpc_controllability
    section: "§4.2.2"
    source: "Fig. 4.11 (b); Tables B.4, B.12"
    claim: 1-mode DPC is at least as successful as 3-mode DPC on Barrier & Shelf.
    comparison: q1_modes
    metric: success
    thesis: "p = 0.015 in favour of one mode (Barrier 0.72 vs 0.54; Shelf 0.87 vs 0.83)"
    checks:
      - {kind: at_least, a: one_mode, b: three_modes}
  - id: s422_modes_time
    protocol: dpc_controllability
    section: "§4.2.2"
    source: "Fig. 4.11 (a); Tables B.4, B.12"
    claim: 1-mode DPC is at least as fast as 3-mode DPC on Barrier & Shelf.
    comparison: q1_modes
    metric: duration_s
    thesis: "p = 0.016 in favour of one mode (Barrier 108 s vs 141 s; Shelf 171 s vs 140 s)"
    checks:
      - {kind: at_most, a: one_mode, b: three_modes}
  - id: s422_modes_competence
    protocol: dpc_controllability
    section: "§4.2.2"
    source: "Fig. 4.11 (c)"
    claim: Perceived competence does not differ between one and three modes.
    comparison: q1_modes
    metric: competence.score
    thesis: p >= .999
    checks:
      - {kind: not_significant, test: mann_whitney, a: one_mode, b: three_modes}
  - id: s423_state_success
    protocol: dpc_controllability
    section: "§4.2.3"
    source: "Fig. 4.12 (a); Tables B.14, B.18"
    claim: DPC is more successful than PCA on Shelf & Pour (p <= 0.001).
    comparison: q2_state
    metric: success
    thesis: "p <= 0.001 (Shelf 0.83 vs 0.50; Pour 0.852 vs 0.333)"
    checks:
      - {kind: above, a: dpc, b: pca, test: mann_whitney, p_max: 0.001}
  - id: s423_state_competence
    protocol: dpc_controllability
    section: "§4.2.3"
    source: "Fig. 4.12 (b)"
    claim: Perceived competence is higher with DPC than with PCA.
    comparison: q2_state
    metric: competence.score
    thesis: p < 0.005
    checks:
      - {kind: above, a: dpc, b: pca, test: mann_whitney, p_max: 0.005}
  - id: s424_similar_success
    protocol: dpc_controllability
    section: "§4.2.4"
    source: "Fig. 4.13; Tables B.13, B.19"
    claim: DPC and Cartesian mode switching are similarly successful.
    comparison: q3_learned_vs_engineered
    metric: success
    thesis: "not significant over Shelf & Pour (Shelf 0.87 vs 1.00; Pour 0.667 vs 0.519)"
    checks:
      - {kind: not_significant, test: mann_whitney, a: dpc, b: cartesian_ms}
  - id: s424_similar_time
    protocol: dpc_controllability
    section: "§4.2.4"
    source: "Fig. 4.13 (a)"
    claim: DPC and Cartesian mode switching take similar times.
    comparison: q3_learned_vs_engineered
    metric: duration_s
    thesis: p = 0.0838
    checks:
      - {kind: not_significant, test: mann_whitney, a: dpc, b: cartesian_ms}
  - id: s424_fewer_switches
    protocol: dpc_controllability
    section: "§4.2.4"
    source: "Fig. 4.13 (b); Tables B.13, B.19"
    claim: DPC needs fewer mode switches than Cartesian mode switching (p <= 0.001).
    comparison: q3_learned_vs_engineered
    metric: mode_switches
    thesis: "p <= 0.001 (Pour 11.89 vs 36.67 switches per trial)"
    checks:
      - {kind: below, a: dpc, b: cartesian_ms, test: mann_whitney, p_max: 0.001}
  - id: s424_similar_workload
    protocol: dpc_controllability
    section: "§4.2.4"
    source: "Fig. 4.13 (c)"
    claim: DPC and Cartesian mode switching give a similar workload (NASA-TLX).
    comparison: q3_learned_vs_engineered
    metric: nasa_tlx.weighted
    thesis: p = 0.52
    checks:
      - {kind: not_significant, test: mann_whitney, a: dpc, b: cartesian_ms}
