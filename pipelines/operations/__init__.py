"""One operation per verb (calibrate, new-object, object, hands, contact, import-arctic, evaluate, export,
report): loaded inputs and settings in, results and statistics out, with every check, warning and refusal
of the verb. The CLI and the dataset runner both call them, so a verb has one set of rules.
"""
