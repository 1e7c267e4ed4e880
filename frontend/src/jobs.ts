// The job states and the job event stream's types, from shared/schemas/events.schema.json (the
// server's job runner, backend/physmotion/server/jobs.py, has the same states; a test checks it).
import {
  ACTIVE_JOB_STATES, RESUMABLE_JOB_STATES, TERMINAL_JOB_STATES,
  type ActiveJobState, type JobEvent, type JobState, type ResumableJobState, type TerminalJobState,
} from './generated/events';

/** the data of any event of the stream (each names its job) */
export type JobEventData = JobEvent['data'];

const has = (states: readonly string[], s: string | undefined) => s !== undefined && states.includes(s);

/** queued or running: the job has not ended */
export const isActive = (s: JobState | undefined): s is ActiveJobState => has(ACTIVE_JOB_STATES, s);
/** done, failed, cancelled or interrupted: the job has ended */
export const isTerminal = (s: JobState | undefined): s is TerminalJobState => has(TERMINAL_JOB_STATES, s);
/** interrupted, failed or cancelled: POST .../resume queues it again */
export const isResumable = (s: JobState | undefined): s is ResumableJobState => has(RESUMABLE_JOB_STATES, s);
