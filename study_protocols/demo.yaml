# yaml-language-server: $schema=../server/protocols/protocol.schema.json
# A small, quick study that `make serve` / `teleop-study serve` creates on first start.
# Two engineered maps and one learned map on the pick-and-place task, in a balanced order (the
# Williams square of three: six sequences), after one practice trial on a held-out task. The
# learned map is SCL trained on scripted pick-and-place demonstrations; it ships with the package
# (models/checkpoints/scl_pick_place.pt, see models/checkpoints/README.md), so a newcomer drives a
# learned map within a minute of cloning. About twelve minutes per participant.
schema_version: 1
name: demo
title: Robot teleoperation demo
description: >
  Practice on the block task, then pick and place with Cartesian and joint-space mode switching
  and a learned map (SCL), one short trial each, with short surveys after each interface.
reference: Demonstration protocol (not a thesis study).
robot: panda
seed: 20240601
consent: |
  This is a demonstration of a robot teleoperation study. You will control a simulated robot arm
  with a gamepad or the keyboard and answer a few short questions. No personal information is
  collected. You can stop at any time by closing the page.

  By continuing you confirm that you are taking part voluntarily.
instructions: |
  Use the left stick (or W/A/S/D) to move the robot and the trigger (or space) to close and open
  the gripper. The mode button (or M) switches which directions the stick moves (some interfaces
  have only one mode), and the reset button (or R) puts the scene back to its start. Each trial
  ends when you complete the task, when the time runs out, or when you press the start/end button.
allow_reset: true

practice:
  task: practice_blocks
  map: cartesian_ms
  config: {mode_set: xy_zyaw_rollpitch}
  n_modes: 3
  trials: 1
  time_limit_s: 60
  instructions: Get used to the controls by picking up a block and putting it in the green area.

blocks:
  - id: pick_place
    task: pick_place
    title: Pick and place
    instructions: Grasp the bottle on the black X and stand it on the green spot.
    condition_order: williams
    conditions:
      - map: cartesian_ms
        config: {mode_set: xy_zyaw_rollpitch}
        n_modes: 3
      - map: joint_ms
        n_modes: 4
      - map: scl
        checkpoint: scl_pick_place.pt
    training: {trials: 0}
    test: {trials: 1, time_limit_s: 60}
    surveys:
      instruments: [competence, nasa_tlx_raw]
      when: after_condition
# A comparison the demo was designed for, pooled over two conditions: `teleop-study analyze` runs it
# beside the per-task tables (comparisons.csv), from the analysis.json the export carries.
analysis:
  comparisons:
    - name: learned_vs_engineered
      title: The learned map against the two engineered ones
      include: [{task: pick_place}]
      groups: {learned: [scl], engineered: [cartesian_ms, joint_ms]}
      metrics: [success, duration_s, mode_switches, competence.score, nasa_tlx.raw]
