%YAML 1.2
---
image_width: 2048
image_height: 2560
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 10500., 0., 1023.5, 0., 10500., 1279.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
