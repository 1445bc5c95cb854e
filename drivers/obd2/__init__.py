"""The vehicle bus: i-MiEV broadcast CAN frames (DBC) and OBD-II over ISO 15765-4.

Public API (see docs/can.md):
- `CanDriver` (driver.py): the daemon's entry point; `state()` -> `VehicleState`, `status()` -> `DriverStatus`.
- `VehicleState`, `Reading`, `Source`, `Gear` (state.py): what the planner reads, with sources and ages.
- `ObdClient`, `ObdStatus`, `ObdState` (client.py): OBD-II probe, requests and polling on any python-can bus.
- `GuardedBus`, `TransmitPolicy` (guard.py): the transmit allow-list.
- `BroadcastDecoder`, `BroadcastEncoder` (broadcast.py), `load_dbc` (dbc.py): the sans-IO broadcast codec.
- `drivers.obd2.codec`: the sans-IO OBD-II codec; `drivers.obd2.pids`: the standard service-01 PID table.
- `drivers.obd2.emulator.EcuEmulator`: an emulated i-MiEV; `drivers.obd2.logs`: CAN log files;
  `drivers.obd2.replay.LogDecoder`: offline decoding of a log.
Modules import python-can, cantools and can-isotp; import them where they are needed.
"""
