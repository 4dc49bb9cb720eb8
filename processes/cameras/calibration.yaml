# Camera calibration (processes/cameras/calibration.py): OpenCV's pinhole and Brown-Conrady model,
# poses tunnel->camera X_c = R(rvec) X_T + tvec (m), pixel (0, 0) at the centre of the top-left pixel.
# F_T: x along the flow, y up, z towards the cameras; the markers are given in F_B (markers.py).
format: dsim-cameras-calibration/1
description: "Design values: five 2048x2048 IR cameras, 12 mm lens, 5.5 um pixels (~51 deg field of view), 2.0-3.0 m from the markers on the pressure side. Replace with a wanding result on the real rig."
cameras:
  # cam0: centre [-0.803, 0.4, 1.871] m, looking along [0.444, 0.21, -0.871]
  - name: cam0
    image_size: [2048, 2048]
    fx: 2178.4
    fy: 2179.1
    cx: 1026.3
    cy: 1019.6
    distortion: {k1: -0.0812, k2: 0.0215, p1: 0.00013, p2: -0.00021, k3: -0.0012}
    rvec: [2.853242, 0.062604, 0.683887]
    tvec: [-0.127945, 0.817777, 1.902986]
  # cam1: centre [-0.298, 1.8, 2.307] m, looking along [0.179, -0.34, -0.923]
  - name: cam1
    image_size: [2048, 2048]
    fx: 2183.9
    fy: 2184.2
    cx: 1020.8
    cy: 1027.9
    distortion: {k1: -0.0768, k2: 0.0188, p1: -9.0e-05, p2: 0.00016, k3: 0.0009}
    rvec: [-2.782238, 0.029962, -0.264892]
    tvec: [-0.158266, 0.901226, 2.795214]
  # cam2: centre [0.283, 1.05, 2.547] m, looking along [-0.052, -0.059, -0.997]
  - name: cam2
    image_size: [2048, 2048]
    fx: 2180.6
    fy: 2181.5
    cx: 1023.1
    cy: 1022.4
    distortion: {k1: -0.0845, k2: 0.0241, p1: 0.00022, p2: 6.0e-05, k3: -0.0021}
    rvec: [-3.081712, 0.003007, 0.080539]
    tvec: [-0.146659, 0.898503, 2.615095]
  # cam3: centre [0.732, 0.45, 2.173] m, looking along [-0.253, 0.217, -0.943]
  - name: cam3
    image_size: [2048, 2048]
    fx: 2176.2
    fy: 2176.6
    cx: 1029.7
    cy: 1018.2
    distortion: {k1: -0.079, k2: 0.0197, p1: -0.00017, p2: -0.00011, k3: 0.0004}
    rvec: [2.899013, -0.034305, -0.380815]
    tvec: [-0.149787, 0.935028, 2.136701]
  # cam4: centre [1.016, 1.65, 1.858] m, looking along [-0.397, -0.344, -0.851]
  - name: cam4
    image_size: [2048, 2048]
    fx: 2185.3
    fy: 2186.0
    cx: 1018.5
    cy: 1025.0
    distortion: {k1: -0.0826, k2: 0.0229, p1: 8.0e-05, p2: 0.00019, k3: -0.0015}
    rvec: [-2.729156, -0.085742, 0.601056]
    tvec: [-0.122996, 0.825464, 2.551645]
markers:  # the rigid-body definition in F_B (m), jig shape
  - {id: 0, name: te0, role: te, station: 0, position: [0.285, 0.075, 0.0]}
  - {id: 1, name: te1, role: te, station: 1, position: [0.285, 0.225, 0.0]}
  - {id: 2, name: te2, role: te, station: 2, position: [0.285, 0.375, 0.0]}
  - {id: 3, name: te3, role: te, station: 3, position: [0.285, 0.525, 0.0]}
  - {id: 4, name: te4, role: te, station: 4, position: [0.285, 0.675, 0.0]}
  - {id: 5, name: te5, role: te, station: 5, position: [0.285, 0.825, 0.0]}
  - {id: 6, name: te6, role: te, station: 6, position: [0.285, 0.975, 0.0]}
  - {id: 7, name: te7, role: te, station: 7, position: [0.285, 1.125, 0.0]}
  - {id: 8, name: te8, role: te, station: 8, position: [0.285, 1.275, 0.0]}
  - {id: 9, name: te9, role: te, station: 9, position: [0.285, 1.425, 0.0]}
  - {id: 10, name: te10, role: te, station: 10, position: [0.285, 1.575, 0.0]}
  - {id: 11, name: te11, role: te, station: 11, position: [0.285, 1.725, 0.0]}
  - {id: 12, name: ref0, role: reference, position: [0.05, 0.03, 0.0]}
  - {id: 13, name: ref1, role: reference, position: [0.25, 0.03, 0.0]}
  - {id: 14, name: ref2, role: reference, position: [0.05, 0.2, 0.0]}
