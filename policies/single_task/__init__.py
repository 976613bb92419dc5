"""Row (a) of the paper's Table 1: one policy per known task on frozen CLS features."""
