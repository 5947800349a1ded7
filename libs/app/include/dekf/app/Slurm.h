#pragma once
/// \file Slurm.h
/// Submitting a batch to Slurm (issue 15, item 5): one job array whose task i runs one piece of
/// the work (a rawlog of dekf-slam's batch, a seed block of dekf-experiment's study) into its own
/// folder, and a merge job that runs after every task (afterany) and writes the tables. The
/// folders must be on a file system that the nodes and the merge job share.

#include <dekf/core/CommandLine.h>

#include <string>
#include <vector>

namespace dekf::app
{
/// The resources and scheduling flags of the command line (--slurm-*).
struct SlurmOptions
{
    int cpus = 1;                    ///< --slurm-cpus: CPUs per task (sbatch --cpus-per-task)
    std::string mem;                 ///< --slurm-mem: memory per task (sbatch --mem, e.g. 4G)
    std::string time;                ///< --slurm-time: time limit per task (sbatch --time)
    std::string partition;           ///< --slurm-partition (sbatch --partition)
    int max_parallel = 0;            ///< --slurm-max-parallel: array throttle (%N; 0: none)
    std::vector<std::string> extra;  ///< --slurm-arg: more sbatch arguments, for both jobs
    bool wait = false;  ///< --slurm-wait: return when the merge job ends, with its exit status

    /// Declares the --slurm-* options on `cl`.
    static void addOptions(core::CommandLine& cl);
    /// Reads them; throws CommandLineError naming the option and its value.
    static SlurmOptions fromCommandLine(const core::CommandLine& cl);
};

/// What was submitted.
struct SlurmSubmission
{
    std::string array_job, merge_job;  ///< job ids
    std::string folder;                ///< the job scripts and the tasks' logs
    int merge_exit = 0;                ///< the merge job's exit status (SlurmOptions::wait)
};

/// Writes `folder`/array.sh and merge.sh and submits them with sbatch: `tasks` array tasks
/// running `task_command` (its argument "{TASK}" replaced by the task's index) and, after all of
/// them, `merge_command`; both run in the current folder. Commands are argument vectors (quoted
/// for the shell here). Throws naming sbatch's message when a submission fails or sbatch is
/// missing.
SlurmSubmission submitToSlurm(const SlurmOptions& opt, const std::string& job_name, size_t tasks,
                              const std::vector<std::string>& task_command,
                              const std::vector<std::string>& merge_command,
                              const std::string& folder);

/// The exit status of a submitting program: 0, or with SlurmOptions::wait the merge job's,
/// said on stderr (naming its log) when it is not 0.
int slurmExitStatus(const std::string& program, const SlurmSubmission& sub, bool waited);

/// This executable's absolute path (what the job scripts run).
std::string selfExecutable();

}  // namespace dekf::app
