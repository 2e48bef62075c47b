"""The blocks of the paper, one module each, named after it.

spa (Sec. 3.1), dsc (14), command_filter (26)-(29), compensation (34), fls (7)-(9), (35)-(36), (56),
(78), hodo (47), (69), fixed_time (44), (57), (66), (79), extraction (60); where the code departs
from the printed paper, the module cites the ERRATA tag that says why.
"""
