name: clutter
description: >
  Two rovers' worth of clutter: pillars (r = 0.4 m) and 1 m boxes in nine rows,
  3.6 m apart, across a 42 m straight path, each row shifted sideways so that the
  rover meets obstacles at varying offsets and weaves from one passage to the next.
  Every free passage between two obstacles is at least 2.4 m wide (2 r_S + 0.35 m
  for the default vehicle, r_S = 1.026 m).
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 42]]
world:
  obstacles:
    - circle: {center: [-6.6, 6.0], radius: 0.4}
    - polygon: [[-3.8, 5.69], [-3.8, 6.69], [-2.8, 6.69], [-2.8, 5.69]]
    - circle: {center: [0.0, 5.75], radius: 0.4}
    - polygon: [[2.8, 5.64], [2.8, 6.64], [3.8, 6.64], [3.8, 5.64]]
    - polygon: [[-5.7, 9.35], [-5.7, 10.35], [-4.7, 10.35], [-4.7, 9.35]]
    - circle: {center: [-1.9, 9.41], radius: 0.4}
    - polygon: [[0.9, 9.1], [0.9, 10.1], [1.9, 10.1], [1.9, 9.1]]
    - circle: {center: [4.7, 9.78], radius: 0.4}
    - circle: {center: [-4.0, 13.14], radius: 0.4}
    - polygon: [[-1.2, 12.56], [-1.2, 13.56], [-0.2, 13.56], [-0.2, 12.56]]
    - circle: {center: [2.6, 13.45], radius: 0.4}
    - polygon: [[5.4, 12.51], [5.4, 13.51], [6.4, 13.51], [6.4, 12.51]]
    - polygon: [[-6.4, 16.07], [-6.4, 17.07], [-5.4, 17.07], [-5.4, 16.07]]
    - circle: {center: [-2.6, 17.02], radius: 0.4}
    - polygon: [[0.2, 16.23], [0.2, 17.23], [1.2, 17.23], [1.2, 16.23]]
    - circle: {center: [4.0, 16.67], radius: 0.4}
    - circle: {center: [-4.6, 20.52], radius: 0.4}
    - polygon: [[-1.8, 19.98], [-1.8, 20.98], [-0.8, 20.98], [-0.8, 19.98]]
    - circle: {center: [2.0, 20.17], radius: 0.4}
    - polygon: [[4.8, 20.13], [4.8, 21.13], [5.8, 21.13], [5.8, 20.13]]
    - polygon: [[-6.8, 23.7], [-6.8, 24.7], [-5.8, 24.7], [-5.8, 23.7]]
    - circle: {center: [-3.0, 23.75], radius: 0.4}
    - polygon: [[-0.2, 23.63], [-0.2, 24.63], [0.8, 24.63], [0.8, 23.63]]
    - circle: {center: [3.6, 24.08], radius: 0.4}
    - circle: {center: [-4.9, 27.43], radius: 0.4}
    - polygon: [[-2.1, 27.08], [-2.1, 28.08], [-1.1, 28.08], [-1.1, 27.08]]
    - circle: {center: [1.7, 27.8], radius: 0.4}
    - polygon: [[4.5, 26.85], [4.5, 27.85], [5.5, 27.85], [5.5, 26.85]]
    - polygon: [[-4.2, 30.55], [-4.2, 31.55], [-3.2, 31.55], [-3.2, 30.55]]
    - circle: {center: [-0.4, 31.45], radius: 0.4}
    - polygon: [[2.4, 30.52], [2.4, 31.52], [3.4, 31.52], [3.4, 30.52]]
    - circle: {center: [6.2, 31.19], radius: 0.4}
    - circle: {center: [-5.6, 35.01], radius: 0.4}
    - polygon: [[-2.8, 34.25], [-2.8, 35.25], [-1.8, 35.25], [-1.8, 34.25]]
    - circle: {center: [1.0, 34.65], radius: 0.4}
    - polygon: [[3.8, 34.55], [3.8, 35.55], [4.8, 35.55], [4.8, 34.55]]
expect: {outcomes: [reached]}
timeout_s: 60
