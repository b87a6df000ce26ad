name: clutter
description: >
  Two rovers' worth of clutter: pillars (r = 0.4 m) and 1 m boxes in nine rows,
  4.32 m apart, across a 42 m straight path, each row shifted sideways so that the
  rover meets obstacles at varying offsets and weaves from one passage to the next.
  Every free passage between two obstacles is at least 2 r_S + 0.3 m wide for the
  default vehicle (r_S = 1.236 m with the sector and motor-lag terms of issue 15).
start: {north: 0.0, east: 0.0, heading_deg: 90}
path:
  waypoints: [[0, 0], [0, 42]]
world:
  obstacles:
    - circle: {center: [-7.92, 3.00], radius: 0.4}
    - polygon: [[-4.46, 2.73], [-4.46, 3.73], [-3.46, 3.73], [-3.46, 2.73]]
    - circle: {center: [0.00, 2.70], radius: 0.4}
    - polygon: [[3.46, 2.67], [3.46, 3.67], [4.46, 3.67], [4.46, 2.67]]
    - polygon: [[-6.74, 7.12], [-6.74, 8.12], [-5.74, 8.12], [-5.74, 7.12]]
    - circle: {center: [-2.28, 7.09], radius: 0.4}
    - polygon: [[1.18, 6.82], [1.18, 7.82], [2.18, 7.82], [2.18, 6.82]]
    - circle: {center: [5.64, 7.54], radius: 0.4}
    - circle: {center: [-4.80, 11.57], radius: 0.4}
    - polygon: [[-1.34, 10.97], [-1.34, 11.97], [-0.34, 11.97], [-0.34, 10.97]]
    - circle: {center: [3.12, 11.94], radius: 0.4}
    - polygon: [[6.58, 10.91], [6.58, 11.91], [7.58, 11.91], [7.58, 10.91]]
    - polygon: [[-7.58, 15.18], [-7.58, 16.18], [-6.58, 16.18], [-6.58, 15.18]]
    - circle: {center: [-3.12, 16.22], radius: 0.4}
    - polygon: [[0.34, 15.38], [0.34, 16.38], [1.34, 16.38], [1.34, 15.38]]
    - circle: {center: [4.80, 15.80], radius: 0.4}
    - circle: {center: [-5.52, 20.42], radius: 0.4}
    - polygon: [[-2.06, 19.88], [-2.06, 20.88], [-1.06, 20.88], [-1.06, 19.88]]
    - circle: {center: [2.40, 20.00], radius: 0.4}
    - polygon: [[5.86, 20.06], [5.86, 21.06], [6.86, 21.06], [6.86, 20.06]]
    - polygon: [[-8.06, 24.34], [-8.06, 25.34], [-7.06, 25.34], [-7.06, 24.34]]
    - circle: {center: [-3.60, 24.30], radius: 0.4}
    - polygon: [[-0.14, 24.26], [-0.14, 25.26], [0.86, 25.26], [0.86, 24.26]]
    - circle: {center: [4.32, 24.70], radius: 0.4}
    - circle: {center: [-5.88, 28.72], radius: 0.4}
    - polygon: [[-2.42, 28.40], [-2.42, 29.40], [-1.42, 29.40], [-1.42, 28.40]]
    - circle: {center: [2.04, 29.16], radius: 0.4}
    - polygon: [[5.50, 28.12], [5.50, 29.12], [6.50, 29.12], [6.50, 28.12]]
    - polygon: [[-4.94, 32.56], [-4.94, 33.56], [-3.94, 33.56], [-3.94, 32.56]]
    - circle: {center: [-0.48, 33.54], radius: 0.4}
    - polygon: [[2.98, 32.52], [2.98, 33.52], [3.98, 33.52], [3.98, 32.52]]
    - circle: {center: [7.44, 33.23], radius: 0.4}
    - circle: {center: [-6.72, 37.81], radius: 0.4}
    - polygon: [[-3.26, 37.00], [-3.26, 38.00], [-2.26, 38.00], [-2.26, 37.00]]
    - circle: {center: [1.20, 37.38], radius: 0.4}
    - polygon: [[4.66, 37.36], [4.66, 38.36], [5.66, 38.36], [5.66, 37.36]]
expect: {outcomes: [reached]}
timeout_s: 60
