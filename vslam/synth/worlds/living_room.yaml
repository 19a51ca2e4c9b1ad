# A living room with a dining corner: the paper's "Living Room" setting, as data.
name: living_room
room:
  size: [8.0, 6.0, 2.6]
  materials: {floor: oak_floor, ceiling: ceiling_white, walls: wall_cream, west: wall_brick,
              north: wall_sage}
ambient: 0.22
lights:
  - {at: [2.6, 3.0, 2.45], intensity: 1.25, falloff: 3.0, color: [1.0, 0.95, 0.85]}
  - {at: [5.6, 3.0, 2.45], intensity: 1.1, falloff: 3.0, color: [1.0, 0.97, 0.92]}
  - {at: [7.6, 5.5, 1.6], intensity: 0.5, falloff: 2.0, color: [1.0, 0.85, 0.7]}
route:
  waypoints: [[2.0, 1.8], [4.0, 1.7], [6.0, 1.8], [6.3, 3.0], [6.0, 4.2], [4.0, 4.3], [2.0, 4.2], [1.7, 3.0]]
  height: 0.55
  max_offset: 0.5
  lateral_noise: 0.06
materials:
  oak_floor: {kind: wood, seed: 1, color: [0.62, 0.44, 0.28], tile: 1.6, planks: 6}
  ceiling_white: {kind: paint, seed: 2, color: [0.92, 0.92, 0.9], tile: 2.0, variation: 0.02}
  wall_cream: {kind: paint, seed: 3, color: [0.86, 0.8, 0.68], tile: 2.0}
  wall_sage: {kind: paint, seed: 4, color: [0.62, 0.7, 0.6], tile: 2.0, variation: 0.05}
  wall_brick: {kind: brick, seed: 5, color: [0.62, 0.32, 0.24], tile: 1.2}
  rug: {kind: carpet, seed: 6, color: [0.55, 0.22, 0.2], tile: 1.0}
  sofa_fabric: {kind: fabric, seed: 7, color: [0.25, 0.32, 0.5], tile: 0.6}
  cushions: {kind: poster, seed: 8, shapes: 14, text: false}
  walnut: {kind: wood, seed: 9, color: [0.4, 0.25, 0.15], tile: 0.8, planks: 3}
  pine: {kind: wood, seed: 10, color: [0.75, 0.58, 0.38], tile: 0.8, planks: 2}
  chair_wood: {kind: wood, seed: 11, color: [0.5, 0.32, 0.2], tile: 0.5, planks: 2}
  books_a: {kind: books, seed: 12}
  books_b: {kind: books, seed: 13}
  tv: {kind: screen, seed: 14}
  picture_a: {kind: poster, seed: 15}
  picture_b: {kind: poster, seed: 16}
  picture_c: {kind: poster, seed: 17}
  picture_d: {kind: poster, seed: 18}
  picture_e: {kind: poster, seed: 19}
  frame_black: {kind: metal, seed: 20, color: [0.08, 0.08, 0.08], tile: 0.5}
  door_white: {kind: wood, seed: 21, color: [0.85, 0.85, 0.82], tile: 1.0, planks: 1, ring: 4}
  plant: {kind: fabric, seed: 22, color: [0.2, 0.45, 0.2], tile: 0.3, weave: 20}
  pot: {kind: stone, seed: 23, color: [0.6, 0.4, 0.3], tile: 0.5}
  marble: {kind: stone, seed: 24, color: [0.85, 0.85, 0.83], tile: 0.8}
  armchair_fabric: {kind: fabric, seed: 25, color: [0.55, 0.4, 0.25], tile: 0.5}
objects:
  - {type: box, at: [4.0, 3.0], size: [2.2, 1.5, 0.01], material: rug, map: stretch}
  - {type: table, at: [4.0, 3.0], size: [1.0, 0.55, 0.42], material: marble, leg_material: walnut}
  - {type: sofa, at: [4.0, 5.5], yaw: 180, size: [2.2, 0.9, 0.85], material: sofa_fabric, cushion_material: cushions}
  - {type: sofa, at: [7.45, 2.2], yaw: 90, size: [1.0, 0.85, 0.8], material: armchair_fabric, movable: true, move: 0.15}
  - {type: box, at: [4.0, 0.25], size: [1.8, 0.45, 0.55], material: walnut}
  - {type: picture, wall: south, along: 3.4, z: 0.62, size: [1.2, 0.7], depth: 0.05, material: tv, frame_material: frame_black}
  - {type: shelf, at: [1.2, 0.2], size: [1.0, 0.35, 1.9], material: pine, books_material: books_a, back_material: wall_cream}
  - {type: shelf, at: [6.6, 0.2], size: [0.8, 0.35, 1.5], material: walnut, books_material: books_b, back_material: wall_cream, levels: 3}
  - {type: table, at: [0.75, 3.0], size: [0.8, 1.4, 0.75], material: walnut}
  - {type: chair, at: [0.75, 1.95], yaw: 0, material: chair_wood, movable: true}
  - {type: chair, at: [0.75, 4.05], yaw: 180, material: chair_wood, movable: true}
  - {type: chair, at: [0.25, 3.0], yaw: -90, material: chair_wood, movable: true}
  - {type: picture, wall: north, along: 2.6, z: 1.25, size: [1.0, 0.7], material: picture_a, frame_material: frame_black}
  - {type: picture, wall: north, along: 4.2, z: 1.35, size: [0.6, 0.8], material: picture_b, frame_material: frame_black}
  - {type: picture, wall: east, along: 3.6, z: 1.2, size: [0.9, 0.6], material: picture_c}
  - {type: picture, wall: west, along: 1.8, z: 1.3, size: [0.8, 0.6], material: picture_d, frame_material: frame_black}
  - {type: picture, wall: south, along: 5.8, z: 1.6, size: [0.7, 0.5], material: picture_e}
  - {type: door, wall: east, along: 0.9, size: [0.9, 2.05], material: door_white, toggle: true}
  - {type: box, at: [7.5, 4.6], size: [0.35, 0.35, 0.45], material: pot}
  - {type: box, at: [7.5, 4.6], z: 0.45, size: [0.5, 0.5, 0.8], material: plant}
  - {type: box, at: [0.4, 5.6], size: [0.45, 0.45, 0.6], material: pine, movable: true, move: 0.1}
