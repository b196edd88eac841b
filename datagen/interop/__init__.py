"""Other projects' grasp formats: ACRONYM's HDF5 files and GraspGen's JSON (the formats and the frame
conversion, `acronym`, `graspgen`), imported grasps through our physics trials (`revalidate`), our
labels of imported grasps against theirs (`compare`) and our validated grasps written in their
formats (`export`).

`acronym` and `graspgen` depend on nothing above `datagen.errors`, so the objects stage imports them
to build an ACRONYM set; `compare` and `export` read whole datasets (through `datagen.tools`) and are
imported by the command line only. This package imports none of its modules, so importing the
formats never pulls in the dataset tools.
"""
