"""The project's own files, read (validated) and written (atomically): object.json, calib.json and
subject.json (project, subject), the solved-sequence folder opened once (sequence_folder), the solutions'
npz files (solutions), the capture provenance they carry (provenance), ARCTIC's npy formats (arctic) and
the check that an output folder can be written (folders).
"""
