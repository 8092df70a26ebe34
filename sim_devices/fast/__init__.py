"""Fast twins (``hil run --twins fast``): each device of a simulated rig as a plain model, without its wire.

A wire twin (``sim_devices.twins``) serves the device side of a protocol (bytes on a pipe, CAN
frames, an EtherCAT process image, shared memory) and the real driver speaks it. A fast twin is
the same device's behaviour as the world sees it (a sensor sampled by the plant, a drive that the
plant follows) with the values the runtime reads and writes kept in the model itself: the
runtime's fast devices (``hil.runtime.fast_devices``) read and write them directly, in the world's
thread, in lockstep. They are for sweeps and tuning; a run compared with a paper, and every
real-time run, uses the wire twins.

``sim_devices.fast.kinds`` registers them by device kind; each model module says what of its wire
twin's path it keeps (scaling, quantisation, delays) and what it drops (faults, bus framing).
"""
