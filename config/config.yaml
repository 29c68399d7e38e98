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

# Defaults for synthetic datasets; each dataset's `synth:` block overrides them.
synth:
  motion: jumping_jacks
  frames: 10
  fps: 30.0
  speed: 1.0
  build: average
  rig: ring
  cameras: 8
  radius: 3.5
  camera_heights: [1.0, 2.2]
  width: 640
  height: 480
  seed: 0
  bvh: null
  bvh_start: 0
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
