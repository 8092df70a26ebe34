"""piezosystem jena piezo amplifiers (NV 40/3 CLE, 30DV50/300, d-Drive) over serial: command sets
(``protocol``) and the rig device (``device``)."""
