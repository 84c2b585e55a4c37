"""What a person looks at: the QA report page, the batch index page, contact heatmaps, mesh exports
(GLB, PLY) and the text lines the commands print. They read solved-sequence folders; they decide nothing.
"""
