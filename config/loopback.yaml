# Everything on 127.0.0.1: emulated sensors, a virtual CAN bus, Zenoh on loopback with multicast scouting off.
# The test suite and `make demo` use this file; it never reaches the car's network.

sensors:
  ldmrs:
    kind: ldmrs
    host: 127.0.0.1
    port: 22002
    mounting: {x: 3.13, y: 0.0, z: 0.40, yaw_deg: 0.0}
    max_range_m: 300.0
  lms_left:
    kind: lms1xx
    host: 127.0.0.1
    protocol: cola-b
    port: 22112
    mounting: {x: 3.07, y: 0.724, z: 0.778, yaw_deg: 46.5}
  lms_right:
    kind: lms1xx
    host: 127.0.0.1
    protocol: cola-b
    port: 22113
    mounting: {x: 3.021, y: -0.768, z: 0.751, yaw_deg: -49.1}

can:
  interface: virtual     # python-can's in-process bus
  channel: atlascar2
  dbc: imiev.dbc

planner:
  attractor: {mode: fixed, x_m: 6.0, y_m: 0.0}

zenoh:
  mode: peer
  listen: ["tcp/127.0.0.1:17447"]
  connect: []
  multicast_scouting: false
  key_prefix: atlascar2
