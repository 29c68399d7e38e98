# perfcap workflow configuration. Every key is documented in config/README.md.

# Datasets to process, by name. Outputs go to results/<name>/.
datasets:
  demo:
    # A built-in synthetic sequence (made by the `synth` rule, with ground truth).
    synth:
      motion: jumping_jacks
      frames: 10
      build: average
      rig: ring
      cameras: 8
      width: 640
      height: 480
      seed: 0
  # A recorded sequence is given by its folder and layout, e.g.:
  # crane:
  #   path: ../shared/data/vlasic_crane
  #   format: vlasic
  #   frames: [0, 19]
  #   overrides:          # per-dataset values of the global sections below
  #     synth: {}
  # Camera videos with background plates and OpenCV calibrations, e.g.:
  # utrecht:
  #   path: ../shared/data/utrecht_4cam
  #   format: video
  #   units: mm             # the checkerboard was measured in millimetres
  #   frames: [0, 99]
  #   until: hull           # silhouettes and hulls only (a seated subject)

# Defaults for synthetic datasets; each dataset's `synth:` block overrides them.
synth:
  motion: jumping_jacks
  frames: 10
  fps: 30.0
  speed: 1.0
  build: average
  shape: null
  clothing: []
  weight_smoothing: 0
  start: 0
  heading: 0.0
  up: "+z"
  model: true
  rig: ring
  cameras: 8
  radius: 3.5
  camera_heights: [1.0, 2.2]
  width: 640
  height: 480
  seed: 0
  bvh: null
  bvh_start: 0
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  calibration_noise:
    pixels: 0.0
    degrees: 0.0
  noise:
    boundary_px: 0.0
    holes: 0
    hole_radius_px: 8.0
    blobs: 0
    blob_radius_px: 8.0
    occluder_fraction: 0.0
    occluder_views: []
    dropped_views: []

# Reference model preparation (patches, bone binding).
model:
  n_patches: 200
  respect_parts: true
  lloyd_iterations: 5
  seed: 0

# Silhouettes of video datasets (format: video) from their takes and background plates.
silhouettes:
  plate_frames: 30
  noise_floor: 2.0
  jitter_px: 0.5
  threshold: 8.0
  shadow: 0.45
  highlight: 1.4
  min_area: 0.001
  max_hole: 0.002
  min_person: 0.005
  consistency: true
  consistency_voxel: 0.02
  support: 0.5
  weak: 0.5

# Visual hull carving.
hull:
  voxel_size: 0.01
  tolerance: 0
  min_views: 2
  outside_policy: no_vote
  box: null

# Body-part partition of the hull points.
partition:
  classifier: knn
  bone: 0.9
  joint: 0.5
  keep_fraction: 0.3
  distance_factor: 1.0
  support: true
  neighbours: 10
  forest_trees: 50
  seed: 0

# Tracking.
track:
  method: huang2013
  lambda_d: 3.0
  lambda_r: 1.0
  joint_rigidity: 0.3
  lambda_b: 10.0
  lambda_l: 100.0
  tangential_weight: 0.1
  max_iterations: 30
  convergence: 0.07
  plateau: 0.003
  sigma_init: 4.0
  sigma_min: 0.3
  sigma_decay: 0.0
  outlier_weight: 0.01
  normal_gate: 0.5
  min_weight: 0.0001
  neighbours: 16
  damping: 0.001
  stiffness_start: 16.0
  stiffness_decay: 0.5
  velocity: 1.0
  bone_jump: 0.2
  energy_jump: 10.0
  retry: true
  recover: true
  recover_limbs: true
  lambda_s: 30.0
  lambda_u: 0.0
  silhouette_px: 2.0
  refine_iterations: 2
  refine_smoothness: 4.0
  consistent_silhouettes: true

# First-frame registration of the built-in body, for datasets without a model/ folder.
register:
  frame: null
  search_px_per_edge: 1.0
  headings: 12
  pitches: [0.0, 20.0, 40.0, 60.0, 80.0]
  hypotheses: 6
  fits: 4
  rounds: 2
  iterations: 15
  lambda_hull: 1.0
  silhouette_px: 2.0
  gate: 0.15
  uncovered_weight: 0.5
  twist: 2.5e-5
  hinge: 2.5e-4
  shape_prior: 4.0e-6
  limits: 1.0e-3
  shape: true
  shape_frames: 7
  shape_stride: 3
  refine_iterations: 4
  refine_frames: false
  smoothness: 4.0
  max_overlap: 25.0
  consistent_silhouettes: true
  seed: 0

# Evaluation. Views held out of every fitting stage (hull, partition, registration,
# tracking) are scored apart: holdout_overlap, the honest figure on real data.
evaluate:
  holdout_views: []

# How Snakemake runs the stages (config/README.md, `workflow`).
workflow:
  chain_frames: 10
  hull_frames: 5
  chain_group: null
