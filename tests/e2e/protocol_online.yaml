# A one-trial protocol with an online: block, for the system check, the consent page's duration
# and the final page's completion code.
schema_version: 1
name: web_online
title: Online test study
robot: panda
seed: 3
consent: |
  This is a test of the online study pages.
instructions: |
  Move the robot with the stick or W A S D.
completion_url: https://panel.example.org/complete?code=ONLINE42
online:
  estimated_duration_min: 25
  completion_code: ONLINE42
  min_frame_rate_fps: 2
  min_window_width_px: 900
  min_window_height_px: 600
blocks:
  - id: pick_place
    task: pick_place
    conditions:
      - map: cartesian_ms
        n_modes: 3
    test: {trials: 1, time_limit_s: 30}
