"""JR3 six-axis F/T sensor on the JR3 PCI receiver: DSP word map (``protocol``) and driver."""
