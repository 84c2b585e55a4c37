"""The file edge, by concern, each sub-package importing only those below it (import-linter holds it):

    cli         parse arguments, call, print (one module per verb)
    demo        the simulated default dataset and the demo run
    runner      articap.toml, manifests, staleness, batches
    operations  one operation per verb: every check, warning and refusal of that verb
    outputs     report and index pages, heatmaps, GLB/PLY exports, printed text
    files       the project's own files and the solved-sequence folder
"""
