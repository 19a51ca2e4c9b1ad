# An open-plan office: desk island, identical office chairs, shelves, whiteboard, posters.
name: office
room:
  size: [9.0, 7.0, 2.8]
  materials: {floor: carpet_tiles, ceiling: ceiling_tiles, walls: wall_grey, east: wall_blue}
ambient: 0.3
lights:
  - {at: [3.0, 3.5, 2.7], intensity: 1.1, falloff: 3.5}
  - {at: [6.0, 3.5, 2.7], intensity: 1.1, falloff: 3.5}
  - {at: [4.5, 1.0, 2.7], intensity: 0.6, falloff: 3.0}
route:
  waypoints: [[2.0, 1.7], [4.5, 1.6], [7.0, 1.7], [7.4, 3.5], [7.0, 5.3], [4.5, 5.4], [2.0, 5.3], [1.6, 3.5]]
  height: 0.6
  max_offset: 0.45
  lateral_noise: 0.05
materials:
  carpet_tiles: {kind: tiles, seed: 31, color: [0.35, 0.37, 0.42], n: 2, grout: [0.3, 0.31, 0.35], jitter: 0.2, tile: 1.0}
  ceiling_tiles: {kind: tiles, seed: 32, color: [0.9, 0.9, 0.88], n: 2, grout: [0.7, 0.7, 0.7], jitter: 0.03, tile: 1.2}
  wall_grey: {kind: paint, seed: 33, color: [0.78, 0.78, 0.76], tile: 2.0}
  wall_blue: {kind: paint, seed: 34, color: [0.5, 0.6, 0.75], tile: 2.0, variation: 0.05}
  desk_top: {kind: wood, seed: 35, color: [0.8, 0.7, 0.55], tile: 1.0, planks: 1, ring: 6}
  desk_leg: {kind: metal, seed: 36, color: [0.3, 0.3, 0.32], tile: 0.5}
  chair_mesh: {kind: fabric, seed: 37, color: [0.12, 0.12, 0.14], tile: 0.3}
  monitor: {kind: screen, seed: 38}
  monitor_b: {kind: screen, seed: 39}
  monitor_c: {kind: screen, seed: 40}
  whiteboard: {kind: poster, seed: 41, background: [0.95, 0.95, 0.95], shapes: 10}
  poster_a: {kind: poster, seed: 42}
  poster_b: {kind: poster, seed: 43}
  poster_c: {kind: poster, seed: 44}
  books_a: {kind: books, seed: 45}
  books_b: {kind: books, seed: 46}
  cabinet: {kind: metal, seed: 47, color: [0.6, 0.62, 0.6], tile: 0.8}
  door: {kind: wood, seed: 48, color: [0.55, 0.4, 0.28], tile: 1.0, planks: 1}
  frame_alu: {kind: metal, seed: 49, color: [0.7, 0.7, 0.72], tile: 0.5}
  plant: {kind: fabric, seed: 50, color: [0.22, 0.5, 0.25], tile: 0.3, weave: 16}
objects:
  - {type: table, at: [4.5, 3.0], size: [3.0, 0.8, 0.74], material: desk_top, leg_material: desk_leg}
  - {type: table, at: [4.5, 4.0], size: [3.0, 0.8, 0.74], material: desk_top, leg_material: desk_leg}
  - {type: box, at: [3.6, 3.15], z: 0.74, size: [0.55, 0.05, 0.35], material: monitor}
  - {type: box, at: [5.4, 3.15], z: 0.74, size: [0.55, 0.05, 0.35], material: monitor_b}
  - {type: box, at: [4.5, 3.85], z: 0.74, size: [0.55, 0.05, 0.35], material: monitor_c}
  - {type: chair, at: [3.6, 2.35], yaw: 0, material: chair_mesh, leg_material: desk_leg, movable: true, move: 0.2}
  - {type: chair, at: [5.4, 2.35], yaw: 0, material: chair_mesh, leg_material: desk_leg, movable: true, move: 0.2}
  - {type: chair, at: [4.5, 4.65], yaw: 180, material: chair_mesh, leg_material: desk_leg, movable: true, move: 0.2}
  - {type: chair, at: [3.2, 4.65], yaw: 180, material: chair_mesh, leg_material: desk_leg, movable: true, move: 0.2}
  - {type: shelf, at: [1.0, 0.2], size: [1.2, 0.35, 2.0], material: cabinet, books_material: books_a, back_material: wall_grey, levels: 5}
  - {type: shelf, at: [8.0, 6.8], yaw: 180, size: [1.2, 0.35, 2.0], material: cabinet, books_material: books_b, back_material: wall_grey, levels: 5}
  - {type: box, at: [8.65, 1.2], size: [0.6, 1.2, 1.1], material: cabinet}
  - {type: whiteboard, wall: north, along: 2.5, z: 0.9, size: [2.0, 1.1], material: whiteboard, frame_material: frame_alu}
  - {type: picture, wall: south, along: 3.5, z: 1.2, size: [0.8, 1.0], material: poster_a}
  - {type: picture, wall: west, along: 3.0, z: 1.1, size: [1.2, 0.8], material: poster_b, frame_material: frame_alu}
  - {type: picture, wall: east, along: 3.2, z: 1.3, size: [0.7, 0.9], material: poster_c}
  - {type: door, wall: south, along: 6.5, size: [0.95, 2.1], material: door, toggle: true}
  - {type: box, at: [0.5, 6.5], size: [0.6, 0.6, 1.3], material: plant}
  - {type: box, at: [8.6, 6.0], size: [0.5, 0.5, 0.9], material: cabinet, movable: true, move: 0.1}
