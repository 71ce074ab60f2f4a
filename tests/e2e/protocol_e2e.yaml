# A short protocol for the web and browser tests: one practice trial, two interfaces on pick and
# place with one test trial each, and all three survey kinds after each interface.
schema_version: 1
name: web_e2e
title: Teleoperation test study
robot: panda
seed: 7
consent: |
  This is a test of the study pages.

  Tick the box to take part.
instructions: |
  Move the robot with the stick or W A S D.
completion_url: https://panel.example.org/complete?code=TEST123
allow_reset: true
practice:
  task: practice_blocks
  map: cartesian_ms
  n_modes: 3
  trials: 1
  time_limit_s: 30
  instructions: Practise the controls.
blocks:
  - id: pick_place
    task: pick_place
    title: Pick and place
    instructions: Grasp the bottle and stand it on the green spot.
    condition_order: williams
    conditions:
      - map: cartesian_ms
        n_modes: 3
      - map: joint_ms
        n_modes: 4
    test: {trials: 1, time_limit_s: 30}
    surveys:
      instruments: [nasa_tlx_weighted, likert, competence]
      when: after_condition
