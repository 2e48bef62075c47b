"""The controller of Ren et al. (Drones 2024, 8, 679), corrected per ERRATA.md, as pure blocks.

One module per block of the paper: spa (Sec. 3.1), dsc (14), command_filter (26)-(29),
compensation (34), fls (7)-(9), (35)-(36), (56), (78), hodo (47), (69), fixed_time (44),
(57), (66), (79), extraction (60); gains holds the design parameters; controller composes the
blocks into one compiled step. The autopilot process (heli-autopilot) is a thin shell.
"""
