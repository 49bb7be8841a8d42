# The planar LED target of Zheng, Zhao, Feng (2018), Table 1. mm, target frame.
# LED 1 is the LED nearest the probe; the nominal probe-tip centre is the origin.
name: paper-table1
leds:
  - [85.0, 0.0, 0.0]
  - [135.0, 0.0, 0.0]
  - [175.0, -5.0, 0.0]
  - [185.0, 0.0, 0.0]
  - [235.0, 0.0, 0.0]
  - [285.0, 0.0, 0.0]
  - [325.0, 5.0, 0.0]
  - [335.0, 0.0, 0.0]
tip: [0.0, 0.0, 0.0]
