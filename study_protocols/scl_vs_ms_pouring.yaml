# yaml-language-server: $schema=../server/protocols/protocol.schema.json
# Thesis §4.1.2, "SCL works comparably to mode-switching (Q2)".
#
# - 14 participants, within-subject: SCL, CAE and Cartesian mode switching (MS) with three modes
#   {x-y, z-yaw, roll-pitch} after Newman et al. (the `xy_zyaw_rollpitch` mode set).
# - Task: Pouring - pick up the cup of beans, pour into the bowl, put the cup back, within 2 minutes.
# - "four two-minute practice trials with each of the control systems", then "three test trials".
# - After each map: the 5-item Likert scale (intuitive, precise, smoothness, undo, control; 1-7) and
#   the NASA-TLX, weighted: §4.1.2 cites Hart & Staveland [47], the weighted original with its 15
#   pairwise comparisons, and reports one score per participant and map, which the weighted score
#   is too; where §4.2 gives per-participant figures (Tables B.11, B.17) they are weighted ones.
# - The thesis does not state how the map order was set; a Williams design (for three maps: all six
#   orders, each carry-over balanced) is used.
# - Analysis in the thesis: Kruskal-Wallis, then Dunn's test.
# - SCL and CAE run on the checkpoints that ship with the package (models/checkpoints/; its
#   README.md says how each was trained, `make checkpoints` rebuilds them).
schema_version: 1
name: scl_vs_ms_pouring
title: Pouring with a robot arm
description: SCL against CAE and three-mode Cartesian mode switching on the pouring task.
reference: Thesis §4.1.2, Fig. 4.1 (c), Figs. 4.3-4.5.
robot: panda
target_n: 14
consent: |
  You are invited to take part in a study of how people control a robot arm with a joystick. You
  will use three different control interfaces to pour beans from a cup into a bowl in a simulated
  environment, and answer short questionnaires after each interface. The session takes about one
  hour. Your answers are stored under a pseudonymous code only. Taking part is voluntary and you may
  stop at any time without giving a reason.
instructions: |
  Move the stick to move the robot; the trigger opens and closes the gripper. Some interfaces have
  several modes: the mode button switches between them. The reset button puts the scene back to its
  start. With each interface you first get four two-minute practice trials, then three test trials.
allow_reset: true
blocks:
  - id: pouring
    task: pouring
    title: Pouring
    instructions: Pick up the cup, pour the beans into the bowl, and put the cup back on its mark.
    condition_order: williams
    conditions:
      - map: scl
        checkpoint: scl_pouring.pt
      - map: cae
        checkpoint: cae_pouring.pt
      - map: cartesian_ms
        config: {mode_set: xy_zyaw_rollpitch}
        n_modes: 3
    training: {trials: 4, time_limit_s: 120}
    test: {trials: 3, time_limit_s: 120}
    surveys:
      instruments: [likert5, nasa_tlx_weighted]
      when: after_condition
# The comparisons of §4.1.2 (Figs. 4.3-4.5): Kruskal-Wallis on the success rates, then Dunn's test;
# the 5-item Likert answers and the NASA-TLX by Dunn's test.
analysis:
  comparisons:
    - name: pouring_interfaces
      title: Pouring, SCL against CAE and mode switching
      reference: "§4.1.2, Figs. 4.3-4.5"
      include: [{task: pouring}]
      groups: {scl: [scl], cae: [cae], ms: [cartesian_ms]}
      metrics: [success, duration_s, mode_switches, likert5.*, nasa_tlx.weighted]
      tests: [kruskal_dunn]
      unit: participant
