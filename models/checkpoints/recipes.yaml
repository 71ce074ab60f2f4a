# Recipes of the action-map checkpoints that ship with teleop-study: one entry per file that a
# shipped protocol names. `teleop-study train-recipes` (`make checkpoints`) rebuilds them all from
# scratch, in this folder, and writes manifest.json and README.md beside them (see models/recipes.py).
#
# How the thesis's schedules were adapted to a 2-core CPU machine (each schedule's `note`):
# B.1.1 trains SCL and DPC for 2000 epochs at Adam 1e-4 and keeps the best of ten seeds (§4.1.1);
# that is 20 000 epochs a map, about 3 CPU-hours on the pick-and-place demonstrations here and
# 12 on pouring. The recipes keep the thesis's architectures, learning rates and Lipschitz bound
# and cut the length: every network gets the same number of gradient steps (4000 of batch 256 a
# seed, whatever the size of its demonstration set) and the best of five seeds is kept. Measured
# before choosing (one seed, ~2000 steps): at B.1.1's 1e-4, SCL reached 0.84 % held-out relative
# reconstruction error on pick and place and DPC 3.0 % on barrier, against 1.0 % and 3.7 % at 1e-3,
# so the thesis's rate stays.
format: teleop-study-recipes
format_version: 1

# Scripted-expert demonstrations (waypoints through IK with seeded noise), ten episodes each (the
# thesis collected 5-60 per task). Seeds start at 1000 so that the screens' scenes (seeds 0-2)
# are not the ones the maps were trained on.
demonstrations:
  table_cleaning_panda: {task: table_cleaning, robot: panda, episodes: 10, seed: 1000}
  pick_place_panda: {task: pick_place, robot: panda, episodes: 10, seed: 1000}
  pouring_panda: {task: pouring, robot: panda, episodes: 10, seed: 1000}
  pick_pour_place_panda: {task: pick_pour_place, robot: panda, episodes: 10, seed: 1000}
  pick_pour_return_panda: {task: pick_pour_return, robot: panda, episodes: 10, seed: 1000}
  barrier_gen3_lite: {task: barrier, robot: gen3_lite, episodes: 10, seed: 1000}
  shelf_gen3_lite: {task: shelf, robot: gen3_lite, episodes: 10, seed: 1000}

schedules:
  closed_form:
    seeds: 1
    thesis: "§4.1: principal components of the demonstrated velocities, without mean-centring."
    note: "PCA is a closed-form fit: nothing to schedule."
  b11:
    steps: 4000
    learning_rate: 1.0e-4
    batch_size: 256
    seeds: 5
    thesis: "B.1.1 (SCL, DPC): two hidden layers of 256 tanh units, Adam 1e-4, batch 256, 2000 epochs, L = 1.0; §4.1.1: the best of ten seeds by validation loss."
    note: "Architecture, learning rate and Lipschitz bound as the thesis; 4000 gradient steps a seed instead of 2000 epochs (46-200 epochs here, by demonstration set) and the best of 5 seeds instead of 10, to fit a 2-core machine (see the header of recipes.yaml)."
  cae:
    steps: 4000
    learning_rate: 1.0e-3
    batch_size: 256
    seeds: 5
    thesis: "§4.1.1 (CAE): two hidden layers of 256 tanh units, the best of ten seeds; no learning rate or length given (the map's defaults: Adam 1e-3, §4.1.3's rate for the AE, batch 256)."
    note: "4000 gradient steps a seed and the best of 5 seeds, as for SCL and DPC."
  odd_maps:
    steps: 4000
    learning_rate: 1.0e-3
    batch_size: 256
    seeds: 5
    thesis: "§4.1.3: NOAH, AE (Loss) and SCL trained with the same hyper-parameters: Adam 1e-3, batch 256, 500-1000 epochs; three linear layers with tanh (NOAH 32 units in the subnetwork and 48 in the hypernetwork, SCL and AE 256)."
    note: "One schedule for all three maps of the study: Adam 1e-3, batch 256, 4000 gradient steps a seed (about 48 epochs of the 21 500 training tuples) and the best of 5 seeds; 500 epochs would be ten times longer."

checks:
  verify_states: 50
  verify_seed: 0
  screen_participants: 3
  screen_seed: 0
  baseline: cartesian_ms

checkpoints:
  # §4.1.1, scl_vs_pca_cae.yaml: PCA, SCL and CAE on table cleaning and pick and place.
  - {file: pca_table_cleaning.pt, map: pca, demos: table_cleaning_panda, schedule: closed_form, studies: [scl_vs_pca_cae]}
  - {file: scl_table_cleaning.pt, map: scl, demos: table_cleaning_panda, schedule: b11, studies: [scl_vs_pca_cae]}
  - {file: cae_table_cleaning.pt, map: cae, demos: table_cleaning_panda, schedule: cae, studies: [scl_vs_pca_cae]}
  - {file: pca_pick_place.pt, map: pca, demos: pick_place_panda, schedule: closed_form, studies: [scl_vs_pca_cae]}
  - {file: scl_pick_place.pt, map: scl, demos: pick_place_panda, schedule: b11, studies: [scl_vs_pca_cae, demo]}
  - {file: cae_pick_place.pt, map: cae, demos: pick_place_panda, schedule: cae, studies: [scl_vs_pca_cae]}
  # §4.1.2, scl_vs_ms_pouring.yaml: SCL and CAE against three-mode Cartesian MS on pouring.
  - {file: scl_pouring.pt, map: scl, demos: pouring_panda, schedule: b11, studies: [scl_vs_ms_pouring]}
  - {file: cae_pouring.pt, map: cae, demos: pouring_panda, schedule: cae, studies: [scl_vs_ms_pouring]}
  # §4.1.3, odd_maps_pick_pour_place.yaml: NOAH, AE (Loss) and SCL with one schedule.
  - {file: noah_pick_pour_place.pt, map: noah, demos: pick_pour_place_panda, schedule: odd_maps, studies: [odd_maps_pick_pour_place]}
  - {file: ae_loss_pick_pour_place.pt, map: ae_loss, demos: pick_pour_place_panda, schedule: odd_maps, studies: [odd_maps_pick_pour_place]}
  - {file: scl_pick_pour_place.pt, map: scl, demos: pick_pour_place_panda, schedule: odd_maps, studies: [odd_maps_pick_pour_place]}
  # §4.2, dpc_controllability.yaml: DPC (1-3 modes) and PCA on the Kinova tasks and on the Panda's Pour.
  - {file: dpc_barrier.pt, map: dpc, demos: barrier_gen3_lite, schedule: b11, studies: [dpc_controllability]}
  - {file: dpc_shelf.pt, map: dpc, demos: shelf_gen3_lite, schedule: b11, studies: [dpc_controllability]}
  - {file: pca_shelf.pt, map: pca, demos: shelf_gen3_lite, schedule: closed_form, studies: [dpc_controllability]}
  - {file: dpc_pick_pour_return.pt, map: dpc, demos: pick_pour_return_panda, schedule: b11, studies: [dpc_controllability]}
  - {file: pca_pick_pour_return.pt, map: pca, demos: pick_pour_return_panda, schedule: closed_form, studies: [dpc_controllability]}
