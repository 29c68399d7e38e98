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
  synth:
    type: object
    additionalProperties: false
    properties:
      motion: {type: string, minLength: 1}
      frames: {type: integer, minimum: 1}
      fps: {type: number, exclusiveMinimum: 0}
      speed: {type: number, exclusiveMinimum: 0}
      build: {type: string, minLength: 1}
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
        format: {type: string, enum: [native, vlasic]}
        frames: {$ref: "#/$defs/frame_range"}
        synth: {$ref: "#/$defs/synth"}
        overrides:
          type: object
          additionalProperties: false
          properties:
            synth: {$ref: "#/$defs/synth"}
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
      rig: ring
      cameras: 8
      radius: 3.5
      camera_heights: [1.0, 2.2]
      width: 640
      height: 480
      seed: 0
      bvh: null
      bvh_start: 0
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
