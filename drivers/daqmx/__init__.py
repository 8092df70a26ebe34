"""NI-DAQmx analog I/O (kind ``daqmx``): ``device`` (the rig device), ``channels`` (scales,
physical channel names, DAQmx error codes; pure, shared with the twin)."""
