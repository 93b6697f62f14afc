# Scene family "living_room": sofa, coffee table, TV, bookcases and pictures.
# Units and conventions: see office.yaml (this folder).
name: living_room
description: A living room with a sofa, armchairs, a coffee table, a TV, bookcases, plants and pictures.

room:
  width: [4.0, 7.5]
  depth: [4.5, 8.0]
  height: [2.5, 3.0]
  wall_colors: [[0.93, 0.9, 0.84], [0.85, 0.8, 0.7], [0.75, 0.82, 0.8], [0.88, 0.78, 0.72], [0.55, 0.6, 0.55]]
  floor_colors: [[0.6, 0.45, 0.3], [0.45, 0.32, 0.2], [0.75, 0.65, 0.5], [0.5, 0.45, 0.42]]
  ceiling_colors: [[0.96, 0.95, 0.92]]
  wall_patterns: {plain: 0.5, stripes: 0.25, panels: 0.25}
  floor_patterns: {planks: 0.6, carpet: 0.25, plain: 0.15}
  color_jitter: 0.05
  wall_targets: true

camera:
  height: [1.0, 1.8]
  tilt_deg: [0.0, 25.0]
  distance: [1.8, 4.5]
  yaw_deg: [-20.0, 20.0]
  wall_gap: [0.2, 0.8]

lighting:
  ambient: [0.15, 0.3]
  sun_intensity: [1.0, 3.5]
  sun_elevation_deg: [25.0, 70.0]
  point_count: [1, 3]
  point_intensity: [3.0, 12.0]
  temperature_k: [2700.0, 5500.0]
  jitter: 0.15

persons:
  area_width: [1.5, 3.5]
  area_depth: [1.0, 2.0]
  pool_size: {train: 40, valid: 10, test: 10}
  posture: {standing: 0.55, sitting: 0.45}
  behaviour: balanced      # or v3: format 3's arms and torso, drawing activity_v3
  activity: {idle: 0.7, pointing: 0.05, touching: 0.04, reaching: 0.04, holding: 0.17}
  activity_v3: {idle: 0.3, pointing: 0.2, touching: 0.2, reaching: 0.1, holding: 0.2}
  torso_follows_target: 0.2
  head_eye_ratio: {mean: 0.6, std: 0.12}
  eye_limit_deg: 35.0
  torso_follow_deg: 45.0
  facing_camera: 0.6
  # bodies: skinned                   # skinned (smooth, deformed by the skeleton) or capsule (format 3's)

furniture:
  - {kind: sofa, count: [1, 1], where: [back, left, right]}
  - {kind: armchair, count: [0, 2], where: [left, right, floor]}
  - {kind: coffee_table, count: [0, 1], where: [floor]}
  - {kind: shelf, count: [1, 2], where: [back, left, right]}
  - {kind: cabinet, count: [1, 2], where: [back, left, right]}
  - {kind: table, count: [0, 1], where: [floor]}
  - {kind: plant, count: [0, 3], where: [back, left, right, floor]}
  - {kind: floor_lamp, count: [0, 2], where: [back, left, right]}

objects:
  - {kind: tv, count: [0, 1], where: [cabinet, wall]}
  - {kind: books, count: [2, 7], where: [shelf]}
  - {kind: book, count: [0, 3], where: [coffee_table, table, cabinet]}
  - {kind: vase, count: [0, 3], where: [shelf, cabinet, coffee_table, table]}
  - {kind: mug, count: [0, 2], where: [coffee_table, table]}
  - {kind: bottle, count: [0, 2], where: [table, cabinet]}
  - {kind: plant_small, count: [0, 2], where: [shelf, cabinet, table]}
  - {kind: box, count: [0, 2], where: [shelf, cabinet]}
  - {kind: picture, count: [1, 4], where: [wall]}
  - {kind: clock, count: [0, 1], where: [wall]}
  - {kind: window, count: [0, 2], where: [wall]}
