"""The FMU import layer: any FMU (FMI 1.0/2.0/3.0, Co-Simulation or Model Exchange) behind the Plant API."""
