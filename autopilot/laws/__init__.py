"""What computes the command besides the paper's blocks: the composed compiled step (``controller``), the
other laws and observers (``pid``, ``ndo``, ``ftdo``), the design parameters (``gains``), their MAVLink
parameter names (``gain_parameters``), the controller registry (``registry``) and what surrounds a user's
controller in the loop (``plugin_step``: its references, actuator path and log buffer). Pure numerics, no I/O.
"""
