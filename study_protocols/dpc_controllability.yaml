# yaml-language-server: $schema=../server/protocols/protocol.schema.json
# Thesis §4.2, "Controllability User Studies" (Table 4.1, Fig. 4.10, Appendix B.1).
#
# Two sites, five between-subject cohorts; enrol with `--site kinova` or `--site franka`.
#
# Kinova Gen3 Lite (33 participants): everyone does Barrier, then Shelf.
# - Practice: three minutes of block pick and place with joint-space mode switching, a map and task
#   combination the main study does not use.
# - Barrier: DPC with 1, 2 or 3 modes, within-subject, in a randomised single-masked order. Only
#   perceived competence was collected for Barrier (Appendix B.1: "We did not collect the NASA-TLX
#   or Likert questionnaire responses for the Barrier task").
# - Shelf: three cohorts of 10 compare DPC against one baseline each: 1-mode DPC, Cartesian mode
#   switching, or PCA. The thesis excluded three of 33 participants from Shelf, so each Kinova
#   cohort targets 11. Cohorts fill least-completed first.
# Franka Panda (19 participants, another institution): Pick, Pour and Place.
# - Practice: three minutes of block pick and place with Cartesian mode switching.
# - DPC against Cartesian mode switching (9 participants) or against PCA (10).
#   §4.2's Pour is "pick up a jar, pour, and place it back on the platform" (Fig. 4.10 c), not
#   §4.1.3's throw into a bin: the registered `pick_pour_return` task (the pick-pour-place scene
#   without the bin; the cup goes back upright on the box).
# Everywhere:
# - "three experimental trials with a given action map"; trial limits were "either 3 or 5 minutes
#   depending on the task complexity": Barrier 3 min; Shelf and Pour 5 min (their mean completion
#   times in Tables B.12 and B.18 approach 3 min).
# - After the three trials of each map: perceived competence, the 10-item Likert scale and the
#   NASA-TLX, weighted (Hart & Staveland, the thesis's reference [47]): every per-participant TLX
#   of Tables B.11 and B.17 (23.333, 52.667, 64.000, ...) is a multiple of 1/3, which the weighted
#   score sum(w_i r_i)/15 of 5-step ratings gives and the raw mean of six (multiples of 5/6) does not.
# - Participants "could reset the task" at any time.
# - DPC and PCA have three modes ordered by eigenvalue; Cartesian mode switching has
#   translation-only, rotation-translation and rotation-only modes (`translation_rotation`).
#   DPC: two hidden layers of 256 tanh units, Adam 1e-4, batch 256, sigma = 0.01, Lipschitz bound
#   1.0 (B.1.1), carried by the map's training config; the shipped checkpoints train for fewer
#   than B.1.1's 2000 epochs and keep the best of fewer seeds (the `b11` schedule of
#   models/checkpoints/recipes.yaml; models/checkpoints/README.md has the figures).
schema_version: 1
name: dpc_controllability
title: Controlling a robot arm in modes
description: Deep principal components (DPC) against fewer modes, PCA and Cartesian mode switching.
reference: Thesis §4.2, Table 4.1, Fig. 4.10, Appendix B.1.
robot: gen3_lite
consent: |
  You are invited to take part in a study of how people control a robot arm with a joystick. You
  will use different control interfaces on simulated pick-and-place tasks and answer short
  questionnaires after each interface. The session takes about one hour. Your answers are stored
  under a pseudonymous code only. Taking part is voluntary and you may stop at any time without
  giving a reason.
instructions: |
  The stick moves the robot and the trigger opens and closes the gripper. The mode button switches
  between the interface's modes, the reset button puts the task back to its start, and the
  start/end button begins and ends a trial. You first practise for three minutes. Then each
  interface gets three trials, followed by questionnaires. You may reset whenever you need to, for
  example after dropping the object or touching an obstacle.
allow_reset: true
block_order: fixed
cohorts:
  - name: kinova_dpc_vs_1mode
    site: kinova
    target_n: 11
    description: Barrier with DPC 1/2/3 modes, then Shelf with DPC against 1-mode DPC.
    practice: &kinova_practice
      task: practice_blocks
      robot: gen3_lite
      map: joint_ms
      n_modes: 3
      trials: 1
      time_limit_s: 180
      instructions: Practise picking up the blocks and putting them in the green area.
    blocks:
      - &barrier
        id: barrier
        task: barrier
        title: Barrier pick and place
        instructions: Move the cube onto the platform without touching the barrier.
        condition_order: random_permutations
        conditions:
          - name: dpc_1mode
            map: dpc
            checkpoint: dpc_barrier.pt
            n_modes: 1
          - name: dpc_2mode
            map: dpc
            checkpoint: dpc_barrier.pt
            n_modes: 2
          - name: dpc
            map: dpc
            checkpoint: dpc_barrier.pt
            n_modes: 3
        training: {trials: 0}
        test: {trials: 3, time_limit_s: 180}
        surveys: [competence]
      - &shelf
        id: shelf
        task: shelf
        title: Shelf pick and place
        instructions: Take the cube from the shelf and put it into the box on the table.
        condition_order: random_permutations
        conditions:
          - name: dpc
            map: dpc
            checkpoint: dpc_shelf.pt
            n_modes: 3
          - name: dpc_1mode
            map: dpc
            checkpoint: dpc_shelf.pt
            n_modes: 1
        training: {trials: 0}
        test: {trials: 3, time_limit_s: 300}
        surveys: &full_surveys [competence, likert, nasa_tlx_weighted]
  - name: kinova_dpc_vs_cartesian
    site: kinova
    target_n: 11
    description: Barrier with DPC 1/2/3 modes, then Shelf with DPC against Cartesian mode switching.
    practice: *kinova_practice
    blocks:
      - *barrier
      - <<: *shelf
        conditions:
          - name: dpc
            map: dpc
            checkpoint: dpc_shelf.pt
            n_modes: 3
          - map: cartesian_ms
            config: {mode_set: translation_rotation}
            n_modes: 3
  - name: kinova_dpc_vs_pca
    site: kinova
    target_n: 11
    description: Barrier with DPC 1/2/3 modes, then Shelf with DPC against PCA.
    practice: *kinova_practice
    blocks:
      - *barrier
      - <<: *shelf
        conditions:
          - name: dpc
            map: dpc
            checkpoint: dpc_shelf.pt
            n_modes: 3
          - map: pca
            checkpoint: pca_shelf.pt
            n_modes: 3
  - name: franka_dpc_vs_cartesian
    site: franka
    target_n: 9
    description: Pour on the Panda, DPC against Cartesian mode switching.
    practice: &franka_practice
      task: practice_blocks
      robot: panda
      map: cartesian_ms
      config: {mode_set: translation_rotation}
      n_modes: 3
      trials: 1
      time_limit_s: 180
      instructions: Practise picking up the blocks and putting them in the green area.
    blocks:
      - &pour
        id: pour
        task: pick_pour_return
        robot: panda
        title: Pour
        instructions: Pick up the cup from the blue box, pour its contents into the red container, then put the cup back on the box.
        condition_order: random_permutations
        conditions:
          - name: dpc
            map: dpc
            checkpoint: dpc_pick_pour_return.pt
            n_modes: 3
          - map: cartesian_ms
            config: {mode_set: translation_rotation}
            n_modes: 3
        training: {trials: 0}
        test: {trials: 3, time_limit_s: 300}
        surveys: *full_surveys
  - name: franka_dpc_vs_pca
    site: franka
    target_n: 10
    description: Pour on the Panda, DPC against PCA.
    practice: *franka_practice
    blocks:
      - <<: *pour
        conditions:
          - name: dpc
            map: dpc
            checkpoint: dpc_pick_pour_return.pt
            n_modes: 3
          - map: pca
            checkpoint: pca_pick_pour_return.pt
            n_modes: 3
# The comparisons of §4.2: the thesis pools tasks and cohorts per research question ("We aggregate
# results between tasks when discussing results that address specific questions") and uses the
# Mann-Whitney test (p < 0.05); the Mood's median test for the Likert answers of Fig. 4.12.
analysis:
  comparisons:
    - name: q1_modes
      title: "Q1: DPC with one mode against three, Barrier & Shelf"
      reference: "§4.2.2, Fig. 4.11"
      include:
        - {task: barrier}
        - {task: shelf, cohorts: [kinova_dpc_vs_1mode]}
      groups: {one_mode: [dpc_1mode], three_modes: [dpc]}
      metrics: [duration_s, success, competence.score]
      tests: [mann_whitney]
    - name: barrier_modes
      title: Barrier, DPC with 1, 2 and 3 modes over the three Kinova cohorts
      reference: "§4.2.1, Table 4.1, Appendix B"
      include: [{task: barrier}]
      groups: {dpc_1mode: [dpc_1mode], dpc_2mode: [dpc_2mode], dpc_3mode: [dpc]}
      metrics: [success, duration_s, mode_switches, competence.score]
    - name: q2_state
      title: "Q2: DPC against PCA, Shelf & Pour"
      reference: "§4.2.3, Fig. 4.12"
      include:
        - {task: shelf, cohorts: [kinova_dpc_vs_pca]}
        - {task: pick_pour_return, cohorts: [franka_dpc_vs_pca]}
      groups: {dpc: [dpc], pca: [pca]}
      metrics: [success, competence.score, likert.*]
      tests: [mann_whitney, mood_median]
    - name: q3_learned_vs_engineered
      title: "Q3: DPC against Cartesian mode switching, Shelf & Pour"
      reference: "§4.2.4, Fig. 4.13"
      include:
        - {task: shelf, cohorts: [kinova_dpc_vs_cartesian]}
        - {task: pick_pour_return, cohorts: [franka_dpc_vs_cartesian]}
      groups: {dpc: [dpc], cartesian_ms: [cartesian_ms]}
      metrics: [duration_s, success, mode_switches, nasa_tlx.weighted]
      tests: [mann_whitney]
