# Scene family "lab": a robotics lab with benches, robot arms, cabinets and a whiteboard.
# Units and conventions: see office.yaml (this folder). Every optional field is listed here with
# its default value, commented out where this spec keeps the default.
name: lab
description: A robotics lab with work benches, robot arms made of primitives, flasks, cabinets and screens.

room:
  width: [4.5, 8.0]
  depth: [5.0, 9.0]
  height: [2.8, 3.6]
  wall_colors: [[0.9, 0.9, 0.9], [0.8, 0.82, 0.85], [0.7, 0.72, 0.7], [0.85, 0.88, 0.8]]
  floor_colors: [[0.55, 0.57, 0.6], [0.35, 0.38, 0.4], [0.6, 0.62, 0.55], [0.7, 0.7, 0.68]]
  ceiling_colors: [[0.92, 0.92, 0.92]]       # default [[0.92, 0.92, 0.9]]
  wall_patterns: {plain: 0.5, tiles: 0.35, panels: 0.15}   # default {plain: 1}
  floor_patterns: {checks: 0.5, plain: 0.3, carpet: 0.2}   # default {plain: 1}
  color_jitter: 0.04                         # default 0.05
  # wall_targets: true
  # ceiling: true

camera:
  height: [1.1, 1.8]                         # default [1.0, 1.8]
  # tilt_deg: [0.0, 25.0]
  distance: [2.0, 4.5]                       # default [1.5, 4.5]
  # yaw_deg: [-20.0, 20.0]
  # wall_gap: [0.2, 0.8]
  # znear: 0.05

lighting:
  ambient: [0.2, 0.4]                        # default [0.15, 0.35]
  sun_intensity: [2.0, 4.5]                  # default [1.5, 4.0]
  sun_elevation_deg: [50.0, 88.0]            # default [35.0, 80.0]
  # point_count: [1, 3]
  point_intensity: [5.0, 15.0]               # default [4.0, 14.0]
  temperature_k: [4500.0, 6500.0]            # default [3000.0, 6500.0]
  jitter: 0.1                                # default 0.15

persons:
  area_width: [1.5, 3.5]                     # default [1.5, 3.0]
  # area_depth: [1.0, 2.0]
  # pool_size: {train: 40, valid: 10, test: 10}
  posture: {standing: 0.8, sitting: 0.2}     # default {standing: 0.65, sitting: 0.35}
  # behaviour: balanced   # or v3: format 3's arms and torso, drawing activity_v3
  activity: {idle: 0.65, pointing: 0.05, touching: 0.05, reaching: 0.05, holding: 0.1, typing: 0.1}
  activity_v3: {idle: 0.2, pointing: 0.2, touching: 0.2, reaching: 0.15, holding: 0.15, typing: 0.1}
  # torso_follows_target: 0.2
  # head_eye_ratio: {mean: 0.6, std: 0.12}
  # eye_limit_deg: 35.0
  # torso_follow_deg: 45.0
  # facing_camera: 0.5
  # bodies: skinned                   # skinned (smooth, deformed by the skeleton) or capsule (format 3's)

furniture:
  # kind: one of armchair bench cabinet chair coffee_table desk floor_lamp plant shelf sofa table
  # count: [min, max] per layout; where: walls (back, left, right) and/or floor
  # colors: palette (default: the kind's own); target: gaze targets allowed (default true)
  # chair: probability of a chair at a desk or bench (default 0)
  - {kind: bench, count: [1, 3], where: [back, left, right], chair: 0.4,
     colors: [[0.9, 0.9, 0.9], [0.6, 0.62, 0.65], [0.2, 0.3, 0.45]]}
  - {kind: table, count: [0, 1], where: [floor], colors: [[0.85, 0.85, 0.85], [0.5, 0.5, 0.52]]}
  - {kind: cabinet, count: [1, 3], where: [back, left, right],
     colors: [[0.75, 0.77, 0.8], [0.5, 0.55, 0.6], [0.85, 0.85, 0.82]]}
  - {kind: shelf, count: [0, 2], where: [back, left, right], colors: [[0.6, 0.62, 0.65], [0.85, 0.85, 0.85]]}
  - {kind: chair, count: [0, 1], where: [floor], target: false}

objects:
  # kind: one of book books bottle box clock desk_lamp flask keyboard laptop monitor mug
  #   picture plant_small poster robot_arm tv vase whiteboard window
  # where: surface kinds (bench cabinet coffee_table desk shelf table) and/or wall
  - {kind: robot_arm, count: [1, 3], where: [bench, table]}
  - {kind: monitor, count: [0, 3], where: [bench]}
  - {kind: laptop, count: [0, 2], where: [bench, table]}
  - {kind: keyboard, count: [0, 1], where: [bench]}
  - {kind: flask, count: [1, 5], where: [bench, shelf, cabinet]}
  - {kind: bottle, count: [0, 3], where: [bench, shelf, cabinet]}
  - {kind: box, count: [1, 4], where: [bench, shelf, cabinet, table]}
  - {kind: books, count: [0, 3], where: [shelf]}
  - {kind: whiteboard, count: [0, 1], where: [wall]}
  - {kind: poster, count: [0, 2], where: [wall]}
  - {kind: clock, count: [0, 1], where: [wall]}
