$schema: "https://json-schema.org/draft/2020-12/schema"
description: perfcap workflow configuration (see config/README.md)
type: object
additionalProperties: false
required: [datasets]

$defs:
  frame_range:
    type: array
    items: {type: integer, minimum: 0}
    minItems: 2
    maxItems: 2
  noise:
    type: object
    additionalProperties: false
    properties:
      boundary_px: {type: number, minimum: 0}
      holes: {type: integer, minimum: 0}
      hole_radius_px: {type: number, minimum: 0}
      blobs: {type: integer, minimum: 0}
      blob_radius_px: {type: number, minimum: 0}
      occluder_fraction: {type: number, minimum: 0, maximum: 1}
      occluder_views: {type: array, items: {type: integer, minimum: 0}}
      dropped_views: {type: array, items: {type: integer, minimum: 0}}
  model:
    type: object
    additionalProperties: false
    properties:
      n_patches: {type: integer, minimum: 1}
      respect_parts: {type: boolean}
      lloyd_iterations: {type: integer, minimum: 0}
      seed: {type: integer, minimum: 0}
  silhouettes:
    type: object
    additionalProperties: false
    properties:
      plate_frames: {type: integer, minimum: 1}
      noise_floor: {type: number, exclusiveMinimum: 0}
      jitter_px: {type: number, minimum: 0}
      threshold: {type: number, exclusiveMinimum: 0}
      shadow: {type: number, minimum: 0, maximum: 1}
      highlight: {type: number, minimum: 1}
      min_area: {type: number, minimum: 0, maximum: 1}
      max_hole: {type: number, minimum: 0, maximum: 1}
      min_person: {type: number, minimum: 0, maximum: 1}
      consistency: {type: boolean}
      consistency_voxel: {type: number, exclusiveMinimum: 0}
      support: {type: number, minimum: 0, maximum: 1}
      weak: {type: number, minimum: 0}
  hull:
    type: object
    additionalProperties: false
    properties:
      voxel_size: {type: number, exclusiveMinimum: 0}
      tolerance: {type: integer, minimum: 0}
      min_views: {type: integer, minimum: 1}
      outside_policy: {type: string, enum: [no_vote, carve]}
      box:
        oneOf:
          - type: "null"
          - type: array
            minItems: 2
            maxItems: 2
            items: {type: array, minItems: 3, maxItems: 3, items: {type: number}}
  partition:
    type: object
    additionalProperties: false
    properties:
      classifier: {type: string, enum: [knn, svm_linear_platt, random_forest]}
      bone: {type: number, minimum: 0, maximum: 1}
      joint: {type: number, minimum: 0, maximum: 1}
      keep_fraction: {type: number, exclusiveMinimum: 0, maximum: 1}
      distance_factor: {type: [number, "null"], minimum: 0}
      support: {type: boolean}
      neighbours: {type: integer, minimum: 1}
      forest_trees: {type: integer, minimum: 1}
      seed: {type: integer, minimum: 0}
  track:
    type: object
    additionalProperties: false
    properties:
      method: {type: string, enum: [huang2013, cagniart2010, articulated_icp]}
      lambda_d: {type: number, minimum: 0}
      lambda_r: {type: number, minimum: 0}
      joint_rigidity: {type: number, minimum: 0}
      lambda_b: {type: number, minimum: 0}
      lambda_l: {type: number, minimum: 0}
      tangential_weight: {type: number, minimum: 0, maximum: 1}
      max_iterations: {type: integer, minimum: 1}
      convergence: {type: number, exclusiveMinimum: 0}
      plateau: {type: number, minimum: 0, maximum: 1}
      sigma_init: {type: number, exclusiveMinimum: 0}
      sigma_min: {type: number, exclusiveMinimum: 0}
      outlier_weight: {type: number, minimum: 0}
      normal_gate: {type: number, minimum: -1, maximum: 1}
      min_weight: {type: number, minimum: 0}
      neighbours: {type: integer, minimum: 1}
      damping: {type: number, minimum: 0}
      bone_jump: {type: number, exclusiveMinimum: 0}
      retry: {type: boolean}
      recover: {type: boolean}
      recover_limbs: {type: boolean}
      stiffness_start: {type: number, minimum: 1}
      stiffness_decay: {type: number, exclusiveMinimum: 0, maximum: 1}
      sigma_decay: {type: number, minimum: 0, maximum: 1}
      velocity: {type: number, minimum: 0}
      energy_jump: {type: number, exclusiveMinimum: 0}
      lambda_s: {type: number, minimum: 0}
      lambda_u: {type: number, minimum: 0}
      silhouette_px: {type: number, exclusiveMinimum: 0}
      refine_iterations: {type: integer, minimum: 0}
      refine_smoothness: {type: number, exclusiveMinimum: 0}
      consistent_silhouettes: {type: boolean}
  shape:
    type: object
    additionalProperties: false
    properties:
      gender: {type: number, minimum: 0, maximum: 1}
      muscle: {type: number, minimum: 0, maximum: 1}
      weight: {type: number, minimum: 0, maximum: 1}
      stature: {type: [number, "null"], minimum: 1.2, maximum: 2.2}
      torso: {type: number, minimum: 0.7, maximum: 1.3}
      head: {type: number, minimum: 0.7, maximum: 1.3}
      shoulders: {type: number, minimum: 0.7, maximum: 1.3}
      hips: {type: number, minimum: 0.7, maximum: 1.3}
      upper_arm: {type: number, minimum: 0.7, maximum: 1.3}
      forearm: {type: number, minimum: 0.7, maximum: 1.3}
      thigh: {type: number, minimum: 0.7, maximum: 1.3}
      shin: {type: number, minimum: 0.7, maximum: 1.3}
      race:
        type: array
        items: {type: number, minimum: 0, maximum: 1}
        minItems: 3
        maxItems: 3
  workflow:
    type: object
    additionalProperties: false
    properties:
      chain_frames: {type: integer, minimum: 1}
      hull_frames: {type: integer, minimum: 1}
      chain_group: {type: [string, "null"], minLength: 1}
  evaluate:
    type: object
    additionalProperties: false
    properties:
      holdout_views:
        type: array
        items: {type: string, minLength: 1}
        uniqueItems: true
  register:
    type: object
    additionalProperties: false
    properties:
      frame: {type: [integer, "null"], minimum: 0}
      search_px_per_edge: {type: number, exclusiveMinimum: 0}
      headings: {type: integer, minimum: 1}
      pitches:
        type: array
        items: {type: number, minimum: -90, maximum: 90}
        minItems: 1
      hypotheses: {type: integer, minimum: 1}
      fits: {type: integer, minimum: 1}
      rounds: {type: integer, minimum: 1}
      iterations: {type: integer, minimum: 1}
      lambda_hull: {type: number, minimum: 0}
      silhouette_px: {type: number, exclusiveMinimum: 0}
      gate: {type: number, exclusiveMinimum: 0}
      uncovered_weight: {type: number, minimum: 0}
      twist: {type: number, minimum: 0}
      hinge: {type: number, minimum: 0}
      shape_prior: {type: number, minimum: 0}
      limits: {type: number, minimum: 0}
      shape: {type: boolean}
      shape_frames: {type: integer, minimum: 1}
      shape_stride: {type: integer, minimum: 1}
      refine_iterations: {type: integer, minimum: 0}
      refine_frames: {type: boolean}
      smoothness: {type: number, minimum: 0}
      max_overlap: {type: number, exclusiveMinimum: 0}
      consistent_silhouettes: {type: boolean}
      seed: {type: integer, minimum: 0}
  synth:
    type: object
    additionalProperties: false
    properties:
      motion: {type: string, minLength: 1}
      frames: {type: integer, minimum: 1}
      fps: {type: number, exclusiveMinimum: 0}
      speed: {type: number, exclusiveMinimum: 0}
      build: {type: string, minLength: 1}
      shape:
        oneOf:
          - type: "null"
          - $ref: "#/$defs/shape"
      clothing:
        type: array
        items: {type: string, enum: [skirt, hair]}
        uniqueItems: true
      weight_smoothing: {type: integer, minimum: 0}
      start: {type: integer, minimum: 0}
      heading: {type: number}
      up: {type: string, enum: ["+z", "+y"]}
      model: {type: boolean}
      rig: {type: string, enum: [ring, humaneva]}
      cameras: {type: integer, minimum: 1}
      radius: {type: number, exclusiveMinimum: 0}
      camera_heights:
        type: array
        items: {type: number}
        minItems: 1
      width: {type: integer, minimum: 16}
      height: {type: integer, minimum: 16}
      seed: {type: integer, minimum: 0}
      bvh: {type: [string, "null"]}
      bvh_start: {type: integer, minimum: 0}
      distortion:
        type: array
        items: {type: number}
        minItems: 5
        maxItems: 5
      calibration_noise:
        type: object
        additionalProperties: false
        properties:
          pixels: {type: number, minimum: 0}
          degrees: {type: number, minimum: 0}
      noise: {$ref: "#/$defs/noise"}

properties:
  datasets:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[A-Za-z0-9_.-]+$"}
    additionalProperties:
      type: object
      additionalProperties: false
      properties:
        path: {type: string, minLength: 1}
        format: {type: string, enum: [native, vlasic, video]}
        frames: {$ref: "#/$defs/frame_range"}
        until: {type: string, enum: [silhouettes, hull, track]}
        units: {type: string, enum: [m, cm, mm]}
        take: {type: string, pattern: "\\{camera\\}"}
        plate: {type: string, minLength: 1}
        calibration: {type: string, minLength: 1}
        frame_offsets:
          type: object
          additionalProperties: {type: integer, minimum: 0}
        up: {type: string, enum: ["+x", "-x", "+y", "-y", "+z", "-z"]}
        fps: {type: number, exclusiveMinimum: 0}
        missing_views: {type: string, enum: [error, skip]}
        synth: {$ref: "#/$defs/synth"}
        overrides:
          type: object
          additionalProperties: false
          properties:
            synth: {$ref: "#/$defs/synth"}
            model: {$ref: "#/$defs/model"}
            silhouettes: {$ref: "#/$defs/silhouettes"}
            hull: {$ref: "#/$defs/hull"}
            partition: {$ref: "#/$defs/partition"}
            track: {$ref: "#/$defs/track"}
            register: {$ref: "#/$defs/register"}
            evaluate: {$ref: "#/$defs/evaluate"}
      oneOf:
        - required: [path]
          not: {required: [synth]}
        - required: [synth]
          not: {required: [path]}
  synth:
    $ref: "#/$defs/synth"
    description: defaults for synthetic datasets, overridden by each dataset's synth block
    default:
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
      calibration_noise: {pixels: 0.0, degrees: 0.0}
      noise:
        boundary_px: 0.0
        holes: 0
        hole_radius_px: 8.0
        blobs: 0
        blob_radius_px: 8.0
        occluder_fraction: 0.0
        occluder_views: []
        dropped_views: []
  model:
    $ref: "#/$defs/model"
    description: reference model preparation (patches, bone binding)
    default: {n_patches: 200, respect_parts: true, lloyd_iterations: 5, seed: 0}
  silhouettes:
    $ref: "#/$defs/silhouettes"
    description: silhouettes of a video dataset from its takes and background plates
    default:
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
  hull:
    $ref: "#/$defs/hull"
    description: visual hull carving
    default: {voxel_size: 0.01, tolerance: 0, min_views: 2, outside_policy: no_vote, box: null}
  partition:
    $ref: "#/$defs/partition"
    description: body-part partition of the hull points
    default:
      classifier: knn
      bone: 0.9
      joint: 0.5
      keep_fraction: 0.3
      distance_factor: 1.0
      support: true
      neighbours: 10
      forest_trees: 50
      seed: 0
  track:
    $ref: "#/$defs/track"
    description: tracking
    default:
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
  register:
    $ref: "#/$defs/register"
    description: first-frame registration of the built-in body (datasets without a model)
    default:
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
  workflow:
    $ref: "#/$defs/workflow"
    description: how Snakemake runs the stages
    default:
      chain_frames: 10
      hull_frames: 5
      chain_group: null
  evaluate:
    $ref: "#/$defs/evaluate"
    description: evaluation settings
    default:
      holdout_views: []
