"""`atlascar2 demo`: the whole chain on loopback (emulated sensors and car, real drivers, fusion, planner).

`world` is the synthetic scene and the emulators' scan sources, `pipeline` wires and runs everything,
`render` turns cycles and events into text or JSON lines. The daemon will grow from `pipeline`.
"""
