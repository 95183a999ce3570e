"""The report: Tables I and II, headline.json and the report's files (tables), the studies,
timing, training and pretraining tables (sections) and what they share (common), the
statistics and verdict rule of the claims (claims), the paper's claims each with its runs and
rule (paper_claims), the authors' published figures (paper_figures), the plots (figures) and
the models' display names (names). It reads metrics files, never trains: it may import the
shared core, data, evaluation and tracking, never training, studies, pipeline or cli, and no
module of it imports torch at module level.
"""
