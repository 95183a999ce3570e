"""The paper's studies and the suite's own: the Fig. 4 studies as runs of the one training
loop (runs: the run keys, their settings and budgets), the budget study (budget), and a
profile's cost on paper (scale). It may import the shared core, training, evaluation and
tracking; never report, pipeline or cli (the pipeline runs the studies, not the reverse).
"""
