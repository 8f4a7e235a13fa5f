# Something happened to a task or one of its subtasks, or to the planner as a whole
# (HOLDING, RESUMED, TARGET_AWAITED, TARGET_JUMPED: task_id 0).

uint8 SUBMITTED=0
uint8 STARTED=1
uint8 SUBTASK_DONE=2
uint8 COMPLETED=3
uint8 CANCELLED=4
uint8 FAILED=5
uint8 REPLANNED=6
uint8 HOLDING=7             # planning failed: robots held, retrying every step (detail: why)
uint8 RESUMED=8             # planning works again after HOLDING
uint8 TARGET_AWAITED=9      # a target is not observed yet; its subtasks wait (detail: target)
uint8 TARGET_JUMPED=10      # a target's pose jumped; its track restarts (detail: target)

Header header
uint32 task_id
uint8 kind                  # one of the constants above
uint32 subtask_id           # meaningful for SUBTASK_DONE (0 otherwise)
string robot                # robot involved, empty when none
string detail               # human-readable detail, e.g. a failure reason
