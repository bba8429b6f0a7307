# A dataset on disk in the iclap-tactile format (a recording or `iclap simulate` output).
#   python experiments/recognize.py dataset=recorded dataset.path=/data/my_objects
kind: recorded
path: ???
object_ids: null        # optional subset of object ids
