"""The report: Tables I and II, headline.json and the report's files (tables), the studies,
timing, training and pretraining tables (sections) and what they share (common), the
statistics and verdict rule of the claims (claims), their bootstrap by the design's units
(resampling), what a test of a given size can decide (evidence), the paper's claims each with
its sentence, runs and rule (paper_claims), claims.md (claims_md), the authors' published
figures (paper_figures), the plots (figures) and the models' display names (names). It reads
metrics files, never trains: it may import the shared core, data, evaluation and tracking,
never training, studies, pipeline or cli, and no module of it imports torch at module level.
"""
