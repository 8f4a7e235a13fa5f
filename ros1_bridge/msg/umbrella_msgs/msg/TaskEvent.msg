# Something happened to a task or one of its subtasks.

uint8 SUBMITTED=0
uint8 STARTED=1
uint8 SUBTASK_DONE=2
uint8 COMPLETED=3
uint8 CANCELLED=4
uint8 FAILED=5
uint8 REPLANNED=6

Header header
uint32 task_id
uint8 kind                  # one of the constants above
uint32 subtask_id           # meaningful for SUBTASK_DONE (0 otherwise)
string robot                # robot involved, empty when none
string detail               # human-readable detail, e.g. a failure reason
