# yaml-language-server: $schema=../server/protocols/protocol.schema.json
# Thesis §4.1.3, "Action maps trained as odd functions behave similarly (Q3)".
#
# - 15 participants, within-subject, on the Franka Panda.
# - Task: Pick, Pour and Place - take the cup from the top of the box, empty it into the middle
#   container, throw it into the bin in the far corner. Outcomes: complete, just missed pour,
#   partial, failed.
# - Mode switching with six modes (three translations, three rotations: the `six_axis` mode set)
#   always comes first "to help familiarize users with the joystick interface"; NOAH, AE (Loss) and
#   SCL follow in a randomised single-blind order (fixed_first, then all 3! orders equally often).
# - Each map: two 2-minute training trials, then two 3-minute test trials.
# - "We included an option to reset the robot to the initial pose at any time during the trial."
# - After each map: the NASA-TLX and the 5-item Likert scale (keywords intuitive, precise,
#   smoothness, undo, control). The TLX is the weighted one: §4.1.3 names no variant, the
#   thesis's TLX reference is Hart & Staveland's weighted original, and the per-participant TLX
#   figures it does report (Tables B.11, B.17) are weighted scores (multiples of 1/3).
# - Models: three linear layers with tanh; NOAH 32 subnetwork / 48 hypernetwork units, SCL and AE
#   256. "trained with the same hyper-parameters": the shipped checkpoints share one schedule (the
#   `odd_maps` schedule of models/checkpoints/recipes.yaml): Adam 1e-3, batch 256, the same number
#   of epochs and the best of the same seeds for all three. The thesis's 500-1000 epochs are cut to
#   fit a 2-core machine; models/checkpoints/README.md gives the epochs, losses and checks.
schema_version: 1
name: odd_maps_pick_pour_place
title: Pick, pour and place with a robot arm
description: Mode switching first, then NOAH, AE (Loss) and SCL in a randomised order.
reference: Thesis §4.1.3, Fig. 4.6, Figs. 4.7-4.9.
robot: panda
target_n: 15
consent: |
  You are invited to take part in a study of how people control a robot arm with a joystick. You
  will use four different control interfaces to pick up a cup, empty it and throw it away in a
  simulated environment, and answer short questionnaires after each interface. The session takes
  about one hour. Your answers are stored under a pseudonymous code only. Taking part is voluntary
  and you may stop at any time without giving a reason.
instructions: |
  Move the stick to move the robot; the trigger opens and closes the gripper. The first interface
  has six modes, one per direction: the mode button switches between them. You may reset the robot
  to its start pose at any time with the reset button. Each interface has two two-minute training
  trials and two three-minute test trials.
allow_reset: true
blocks:
  - id: pick_pour_place
    task: pick_pour_place
    title: Pick, pour and place
    instructions: Take the cup from the top of the box, empty it into the middle container, then throw it into the bin in the far corner.
    condition_order: {scheme: fixed_first, first: 1, then: random_permutations}
    conditions:
      - map: cartesian_ms
        config: {mode_set: six_axis}
        n_modes: 6
      - map: noah
        checkpoint: noah_pick_pour_place.pt
      - map: ae_loss
        checkpoint: ae_loss_pick_pour_place.pt
      - map: scl
        checkpoint: scl_pick_pour_place.pt
    training: {trials: 2, time_limit_s: 120}
    test: {trials: 2, time_limit_s: 180}
    surveys:
      instruments: [nasa_tlx_weighted, likert5]
      when: after_condition
# The comparisons of §4.1.3 (Figs. 4.7-4.9): Dunn's test on the NASA-TLX and the 5-item Likert
# answers across the four maps; the subtask outcomes of Fig. 4.9; and the three odd maps alone,
# which the section finds not significantly different.
analysis:
  comparisons:
    - name: four_maps
      title: Pick, pour and place, four maps
      reference: "§4.1.3, Figs. 4.7-4.9"
      include: [{task: pick_pour_place}]
      groups: {ms: [cartesian_ms], noah: [noah], ae_loss: [ae_loss], scl: [scl]}
      metrics: [success, outcome.*, nasa_tlx.weighted, likert5.*]
      tests: [kruskal_dunn]
      unit: participant
    - name: odd_maps
      title: Pick, pour and place, the three odd maps
      reference: "§4.1.3"
      include: [{task: pick_pour_place}]
      groups: {noah: [noah], ae_loss: [ae_loss], scl: [scl]}
      metrics: [success, duration_s, nasa_tlx.weighted]
      tests: [kruskal_dunn]
      unit: participant
