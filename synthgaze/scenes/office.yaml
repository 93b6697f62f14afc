# Scene family "office": an office corner with desks, monitors, shelves and a whiteboard.
#
# Units: metres, degrees, sRGB colours in [0, 1]. Ranges are [min, max] (a single number
# means exactly that value); weights are {choice: weight}. World frame: z up, floor at
# z = 0; the camera stands near the front wall (y = 0) and looks towards the back wall;
# "left" is the wall at x = 0 and "right" the one at x = width, as the camera sees them.
# Optional fields fall back to the defaults shown in the comments of lab.yaml (this folder).
name: office
description: An open-plan office corner with desks, monitors, shelves, cabinets and a whiteboard.

room:
  width: [4.0, 7.0]          # x extent
  depth: [4.5, 8.0]          # y extent (grown when the camera distance needs it)
  height: [2.6, 3.2]
  wall_colors: [[0.92, 0.92, 0.9], [0.85, 0.87, 0.9], [0.9, 0.86, 0.78], [0.7, 0.75, 0.72], [0.6, 0.64, 0.7]]
  floor_colors: [[0.45, 0.45, 0.47], [0.3, 0.32, 0.36], [0.6, 0.5, 0.38], [0.25, 0.28, 0.35]]
  ceiling_colors: [[0.95, 0.95, 0.93]]
  wall_patterns: {plain: 0.55, stripes: 0.1, panels: 0.2, tiles: 0.15}
  floor_patterns: {carpet: 0.5, checks: 0.25, plain: 0.15, planks: 0.1}
  color_jitter: 0.05         # std of the multiplicative colour jitter
  wall_targets: true         # points on the walls may be gaze targets
  ceiling: true

camera:                      # an Azure Kinect on a tripod
  height: [1.0, 1.8]         # above the floor
  tilt_deg: [0.0, 25.0]      # downwards
  distance: [1.8, 4.2]       # horizontal, to the centre of the persons' area
  yaw_deg: [-20.0, 20.0]
  wall_gap: [0.2, 0.8]       # from the front wall
  znear: 0.05

lighting:
  ambient: [0.15, 0.35]
  sun_intensity: [1.5, 4.0]         # directional light (ceiling key light or window sun)
  sun_elevation_deg: [40.0, 85.0]
  point_count: [1, 3]
  point_intensity: [4.0, 14.0]
  temperature_k: [3500.0, 6500.0]
  jitter: 0.15                      # per-frame relative jitter of every intensity

persons:
  area_width: [1.5, 3.0]     # across the view
  area_depth: [1.0, 2.0]     # along the view
  pool_size: {train: 40, valid: 10, test: 10}
  posture: {standing: 0.6, sitting: 0.4}
  behaviour: balanced      # or v3: format 3's arms and torso, drawing activity_v3
  activity: {idle: 0.55, pointing: 0.04, touching: 0.04, reaching: 0.04, holding: 0.08, typing: 0.25}
  activity_v3: {idle: 0.2, pointing: 0.15, touching: 0.15, reaching: 0.1, holding: 0.15, typing: 0.25}
  torso_follows_target: 0.2
  head_eye_ratio: {mean: 0.6, std: 0.12}
  eye_limit_deg: 35.0
  torso_follow_deg: 45.0
  facing_camera: 0.55
  # bodies: skinned                   # skinned (smooth, deformed by the skeleton) or capsule (format 3's)

furniture:
  - {kind: desk, count: [1, 3], where: [back, left, right], chair: 0.85}
  - {kind: shelf, count: [0, 2], where: [back, left, right]}
  - {kind: cabinet, count: [0, 2], where: [back, left, right]}
  - {kind: table, count: [0, 1], where: [floor]}
  - {kind: chair, count: [0, 1], where: [floor], target: false}
  - {kind: plant, count: [0, 2], where: [back, left, right, floor]}

objects:
  - {kind: monitor, count: [1, 4], where: [desk]}
  - {kind: laptop, count: [0, 2], where: [desk, table]}
  - {kind: keyboard, count: [0, 2], where: [desk]}
  - {kind: mug, count: [0, 3], where: [desk, table, cabinet]}
  - {kind: bottle, count: [0, 2], where: [desk, table, cabinet]}
  - {kind: books, count: [1, 6], where: [shelf, cabinet]}
  - {kind: box, count: [0, 3], where: [shelf, cabinet, desk]}
  - {kind: desk_lamp, count: [0, 1], where: [desk]}
  - {kind: plant_small, count: [0, 2], where: [shelf, cabinet, desk]}
  - {kind: whiteboard, count: [0, 1], where: [wall]}
  - {kind: poster, count: [0, 2], where: [wall]}
  - {kind: clock, count: [0, 1], where: [wall]}
  - {kind: window, count: [0, 1], where: [wall]}
