name: plate of four cones
points: {C1: [0, 0, 0], C2: [80, 0, 0], C3: [0, 60, 0], C4: [80, 60, 6]}
point_std: 0.01
