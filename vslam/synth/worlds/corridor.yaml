# A long corridor with a row of identical doors on both sides (repeated structure that tempts
# false matches), benches and a few unique pictures; the route runs down one side and back.
name: corridor
room:
  size: [22.0, 3.0, 2.6]
  materials: {floor: lino, ceiling: ceiling, walls: wall, east: end_wall, west: end_wall_b}
ambient: 0.28
lights:
  - {at: [4.0, 1.5, 2.55], intensity: 0.9, falloff: 2.5}
  - {at: [11.0, 1.5, 2.55], intensity: 0.9, falloff: 2.5}
  - {at: [18.0, 1.5, 2.55], intensity: 0.9, falloff: 2.5}
route:
  # U-turns of 0.7 m radius, 1.3 m before the end walls, at no more than 35 deg/s: a robot turning
  # on the spot in front of a plain wall from half a metre sees nothing to track (no system can)
  waypoints: [[2.0, 0.8], [7.0, 0.75], [12.0, 0.8], [17.0, 0.75], [20.0, 0.8], [20.49, 1.005], [20.7, 1.5], [20.49, 1.995], [20.0, 2.2], [17.0, 2.25], [12.0, 2.2], [7.0, 2.25], [2.0, 2.2], [1.51, 1.995], [1.3, 1.5], [1.51, 1.005]]
  height: 0.55
  max_offset: 0.15
  lateral_noise: 0.03
  max_turn_deg_s: 35
materials:
  lino: {kind: tiles, seed: 61, color: [0.6, 0.58, 0.5], n: 4, grout: [0.45, 0.43, 0.38], jitter: 0.15, tile: 1.2}
  ceiling: {kind: tiles, seed: 62, color: [0.9, 0.9, 0.88], n: 2, grout: [0.7, 0.7, 0.7], jitter: 0.03, tile: 1.2}
  wall: {kind: paint, seed: 63, color: [0.82, 0.8, 0.74], tile: 2.0}
  end_wall: {kind: brick, seed: 64, color: [0.55, 0.3, 0.22], tile: 1.2}
  end_wall_b: {kind: poster, seed: 65}
  door: {kind: wood, seed: 66, color: [0.5, 0.33, 0.2], tile: 1.0, planks: 1}
  door_frame: {kind: metal, seed: 67, color: [0.25, 0.25, 0.27], tile: 0.5}
  bench: {kind: wood, seed: 68, color: [0.7, 0.55, 0.35], tile: 0.6, planks: 3}
  skirting: {kind: metal, seed: 69, color: [0.2, 0.2, 0.2], tile: 1.0}
  pic_a: {kind: poster, seed: 70}
  pic_b: {kind: poster, seed: 71}
  pic_c: {kind: poster, seed: 72}
  pic_d: {kind: poster, seed: 73}
  pic_e: {kind: poster, seed: 74}
  pic_f: {kind: poster, seed: 75}
  notice: {kind: poster, seed: 76, background: [0.8, 0.7, 0.4]}
  pic_g: {kind: poster, seed: 78}
  pic_h: {kind: poster, seed: 79}
  pic_i: {kind: poster, seed: 80}
  notice_b: {kind: poster, seed: 81, background: [0.6, 0.75, 0.85]}
  bin: {kind: metal, seed: 77, color: [0.3, 0.45, 0.3], tile: 0.5}
objects:
  - {type: door, wall: south, along: 3.0, size: [0.9, 2.05], material: door, frame_material: door_frame}
  - {type: door, wall: south, along: 8.0, size: [0.9, 2.05], material: door, frame_material: door_frame, toggle: true}
  - {type: door, wall: south, along: 13.0, size: [0.9, 2.05], material: door, frame_material: door_frame}
  - {type: door, wall: south, along: 18.0, size: [0.9, 2.05], material: door, frame_material: door_frame}
  - {type: door, wall: north, along: 3.0, size: [0.9, 2.05], material: door, frame_material: door_frame}
  - {type: door, wall: north, along: 8.0, size: [0.9, 2.05], material: door, frame_material: door_frame}
  - {type: door, wall: north, along: 13.0, size: [0.9, 2.05], material: door, frame_material: door_frame, toggle: true}
  - {type: door, wall: north, along: 18.0, size: [0.9, 2.05], material: door, frame_material: door_frame}
  - {type: picture, wall: south, along: 5.5, z: 1.2, size: [0.9, 0.6], material: pic_a}
  - {type: picture, wall: south, along: 10.6, z: 1.3, size: [0.6, 0.8], material: pic_b}
  - {type: picture, wall: south, along: 15.5, z: 1.1, size: [1.0, 0.7], material: pic_c}
  - {type: picture, wall: north, along: 5.6, z: 1.25, size: [0.8, 0.6], material: pic_d}
  - {type: picture, wall: north, along: 10.5, z: 1.1, size: [0.7, 0.9], material: pic_e}
  - {type: picture, wall: north, along: 15.6, z: 1.2, size: [1.1, 0.6], material: pic_f}
  - {type: picture, wall: south, along: 19.6, z: 1.3, size: [0.5, 0.7], material: notice}
  # low posters on the side walls where the camera (0.55 m up) looks half-way through a U-turn
  - {type: picture, wall: south, along: 20.3, z: 0.3, size: [1.2, 0.8], material: pic_g}
  - {type: picture, wall: north, along: 0.5, z: 0.3, size: [1.2, 0.8], material: pic_h}
  - {type: picture, wall: south, along: 0.5, z: 0.3, size: [1.2, 0.8], material: pic_i}
  - {type: picture, wall: north, along: 20.3, z: 0.3, size: [1.2, 0.8], material: notice_b}
  - {type: box, at: [11.0, 0.2], size: [1.4, 0.4, 0.45], material: bench, movable: true, move: 0.1}
  - {type: box, at: [16.0, 2.8], size: [1.4, 0.4, 0.45], material: bench, movable: true, move: 0.1}
  - {type: box, at: [6.8, 2.82], size: [0.35, 0.35, 0.6], material: bin, movable: true, move: 0.08}
  - {type: box, at: [11.0, 0.01], size: [22.0, 0.02, 0.1], material: skirting}
  - {type: box, at: [11.0, 2.99], size: [22.0, 0.02, 0.1], material: skirting}
