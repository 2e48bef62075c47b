"""What computes the command besides the paper's blocks: the composed compiled step (``controller``), the
other laws and observers (``pid``, ``ndo``, ``ftdo``), the design parameters (``gains``), their MAVLink
parameter names (``gain_parameters``) and the controller registry (``registry``). Pure numerics, no I/O.
"""
