"""What a person looks at: the QA report page, the batch index page, contact heatmaps, mesh exports
(GLB, PLY), contact.npz with its heatmaps written as a contact run labels them, and the text lines the
commands print. They read solved-sequence folders; they decide nothing.
"""
