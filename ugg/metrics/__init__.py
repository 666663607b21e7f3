"""Evaluation metrics of generated grasps (DESIGN §7, the paper's Table 1): pure functions.

- ``ugg.metrics.q1``: the epsilon grasp quality Q1 of a hand pose on an object
  given as surface points with outward normals;
- ``ugg.metrics.entropy``: the joint-angle entropy of a set of grasps.

Success and penetration are labels of the trial protocol (``success``,
``max_penetration_m`` in the shards), not recomputed here.
"""
