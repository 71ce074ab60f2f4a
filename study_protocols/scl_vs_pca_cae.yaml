# yaml-language-server: $schema=../server/protocols/protocol.schema.json
# Thesis §4.1.1, "SCL perform as well or better than prior learned action maps (Q1)".
#
# - 13 participants, within-subject: every participant uses PCA, SCL and CAE on both tasks.
# - Tasks in a fixed order: Table Cleaning (60 s), then Pick and Place (90 s).
# - "For each task, participants were given five minutes to practice, and two attempts at the task."
#   The thesis does not say whether the five minutes are shared by the three maps; we read them as
#   one five-minute training trial with each map before its two attempts.
# - "randomizing the order of models each participant used for each task", single-blind: each
#   task's map order is drawn independently from all 3! orders (every order used equally often).
# - PCA is uncentred with one mode (two components); SCL and CAE have two hidden layers of 256 tanh
#   units (the maps' own defaults carry the architecture). The checkpoints ship with the package
#   (models/checkpoints/, overridden by TELEOP_CHECKPOINT_DIR); models/checkpoints/recipes.yaml
#   says how each was trained and `make checkpoints` rebuilds them.
# - §4.1.1 reports success rates only: no questionnaires are scheduled.
# - The thesis does not mention resets for this study; the platform default (allowed) is kept.
schema_version: 1
name: scl_vs_pca_cae
title: Controlling a robot arm with a joystick
description: SCL against PCA and CAE on table cleaning and pick and place (success rates).
reference: Thesis §4.1.1, Fig. 4.1 (a, b), Fig. 4.2.
robot: panda
target_n: 13
consent: |
  You are invited to take part in a study of how people control a robot arm with a joystick. You
  will use three different control interfaces on two tasks in a simulated environment. The session
  takes about 45 minutes. Your answers are stored under a pseudonymous code only. Taking part is
  voluntary and you may stop at any time without giving a reason.
instructions: |
  Move the stick to move the robot; the trigger opens and closes the gripper. The reset button puts
  the scene back to its start position. Each task is practised for five minutes with each interface
  before two attempts. Interfaces are called A, B and C; they may behave differently.
allow_reset: true
block_order: fixed
blocks:
  - id: table_cleaning
    task: table_cleaning
    title: Table cleaning
    instructions: Push the five small objects out of the marked boundary within 60 seconds.
    condition_order: random_permutations
    conditions:
      - map: pca
        checkpoint: pca_table_cleaning.pt
        n_modes: 1
      - map: scl
        checkpoint: scl_table_cleaning.pt
      - map: cae
        checkpoint: cae_table_cleaning.pt
    training: {trials: 1, time_limit_s: 300}
    test: {trials: 2, time_limit_s: 60}
  - id: pick_place
    task: pick_place
    title: Pick and place
    instructions: Grasp the bottle on the black X and move it to the marked spot within 90 seconds.
    condition_order: random_permutations
    conditions:
      - map: pca
        checkpoint: pca_pick_place.pt
        n_modes: 1
      - map: scl
        checkpoint: scl_pick_place.pt
      - map: cae
        checkpoint: cae_pick_place.pt
    training: {trials: 1, time_limit_s: 300}
    test: {trials: 2, time_limit_s: 90}
# The comparisons of §4.1.1: Fig. 4.2 reports each task's success rates, and the test is "the number
# of successful trials for each participant" (every participant uses every map: paired tests on each
# participant's success rate, Friedman then Conover; per-trial tests as well).
analysis:
  comparisons:
    - name: table_cleaning_success
      title: Table cleaning, success per participant
      reference: "§4.1.1, Fig. 4.2"
      include: [{task: table_cleaning}]
      groups: {scl: [scl], pca: [pca], cae: [cae]}
      metrics: [success, duration_s]
      unit: participant
    - name: pick_place_success
      title: Pick and place, success per participant
      reference: "§4.1.1, Fig. 4.2"
      include: [{task: pick_place}]
      groups: {scl: [scl], pca: [pca], cae: [cae]}
      metrics: [success, duration_s]
      unit: participant
    - name: both_tasks_trials
      title: Table cleaning and pick and place, per trial
      reference: "§4.1.1"
      include: [{task: table_cleaning}, {task: pick_place}]
      groups: {scl: [scl], pca: [pca], cae: [cae]}
      metrics: [success]
      tests: [mann_whitney, kruskal_dunn]
