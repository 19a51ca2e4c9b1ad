# A hall of four identical bays (same posters, doors and benches every 3.5 m, periodic floor
# tiles): places that look the same but are not. Driven one way, any loop closure is false.
name: identical_bays
room:
  size: [14.0, 3.0, 2.6]
  materials: {floor: tiles, ceiling: ceiling, walls: wall, east: wall, west: wall}
ambient: 0.3
lights:
  - {at: [1.75, 1.5, 2.55], intensity: 0.8, falloff: 2.5}
  - {at: [5.25, 1.5, 2.55], intensity: 0.8, falloff: 2.5}
  - {at: [8.75, 1.5, 2.55], intensity: 0.8, falloff: 2.5}
  - {at: [12.25, 1.5, 2.55], intensity: 0.8, falloff: 2.5}
route:
  waypoints: [[0.8, 1.5], [7.0, 1.5], [13.2, 1.5], [13.4, 2.0], [13.2, 2.5], [7.0, 2.5], [0.8, 2.5], [0.6, 2.0]]
  height: 0.6
  max_offset: 0.05
  lateral_noise: 0.02
materials:
  tiles: {kind: tiles, seed: 81, color: [0.6, 0.58, 0.52], n: 2, grout: [0.4, 0.4, 0.36], jitter: 0.0, tile: 1.75}
  ceiling: {kind: tiles, seed: 82, color: [0.9, 0.9, 0.88], n: 2, grout: [0.7, 0.7, 0.7], jitter: 0.0, tile: 1.75}
  wall: {kind: paint, seed: 83, color: [0.8, 0.79, 0.74], tile: 2.0}
  poster: {kind: poster, seed: 84}
  poster_b: {kind: poster, seed: 85}
  door: {kind: wood, seed: 86, color: [0.5, 0.33, 0.2], tile: 1.0, planks: 1}
  frame: {kind: metal, seed: 87, color: [0.25, 0.25, 0.27], tile: 0.5}
  bench: {kind: wood, seed: 88, color: [0.7, 0.55, 0.35], tile: 0.6, planks: 3}
objects:
  - {type: picture, wall: south, along: 1.2, z: 1.3, size: [1.0, 0.7], material: poster}
  - {type: picture, wall: south, along: 4.7, z: 1.3, size: [1.0, 0.7], material: poster}
  - {type: picture, wall: south, along: 8.2, z: 1.3, size: [1.0, 0.7], material: poster}
  - {type: picture, wall: south, along: 11.7, z: 1.3, size: [1.0, 0.7], material: poster}
  - {type: door, wall: south, along: 2.6, size: [0.9, 2.05], material: door, frame_material: frame}
  - {type: door, wall: south, along: 6.1, size: [0.9, 2.05], material: door, frame_material: frame}
  - {type: door, wall: south, along: 9.6, size: [0.9, 2.05], material: door, frame_material: frame}
  - {type: door, wall: south, along: 13.1, size: [0.9, 2.05], material: door, frame_material: frame}
  - {type: picture, wall: north, along: 1.75, z: 1.2, size: [1.2, 0.8], material: poster_b}
  - {type: picture, wall: north, along: 5.25, z: 1.2, size: [1.2, 0.8], material: poster_b}
  - {type: picture, wall: north, along: 8.75, z: 1.2, size: [1.2, 0.8], material: poster_b}
  - {type: picture, wall: north, along: 12.25, z: 1.2, size: [1.2, 0.8], material: poster_b}
  - {type: box, at: [1.75, 2.75], size: [1.2, 0.4, 0.45], material: bench}
  - {type: box, at: [5.25, 2.75], size: [1.2, 0.4, 0.45], material: bench}
  - {type: box, at: [8.75, 2.75], size: [1.2, 0.4, 0.45], material: bench}
  - {type: box, at: [12.25, 2.75], size: [1.2, 0.4, 0.45], material: bench}
