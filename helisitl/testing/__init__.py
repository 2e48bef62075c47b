"""The test machinery of heli-sitl, for this repository's tests and for users' own: the pytest plugin
(:mod:`.plugin`), the harness that brings a run up on real processes (:mod:`.harness`: the launcher's run
plan and supervisor), the in-process flight (:mod:`.flight`), the options and assertions (:mod:`.options`),
client helpers (:mod:`.clients`) and hostile MAVLink frames (:mod:`.hostile`). It sits above the run layer
and nothing in the product imports it. Importing the package loads none of its modules (the plugin loads
in every pytest session: it pays only for what a test uses).
"""
