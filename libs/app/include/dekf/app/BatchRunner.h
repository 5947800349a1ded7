#pragma once
/// \file BatchRunner.h
/// `dekf-slam` over several rawlogs: N runs in parallel threads (each owns its stages), each
/// into OUT/<stem>/, and one table OUT/batch_summary.csv + OUT/batch_summary.md. A failing run
/// does not stop the others; its row says why.

#include <dekf/app/SlamApp.h>

#include <string>
#include <utility>
#include <vector>

namespace dekf::app
{
/// One row of the batch table.
struct BatchRow
{
    std::string rawlog;
    std::string out_dir;
    bool started = false;  ///< false: not run (the batch was interrupted before it)
    bool ok = false;
    std::string error;  ///< one line: why it failed, or (ok, partial input) the first bad record
    double wall_s = 0;
    RunFigures figures;
    /// --resume: the run was complete from an earlier batch and not redone; its table lines
    /// and status are those it had then.
    bool resumed = false;
    std::string resumed_status, resumed_csv, resumed_md;
};

class BatchRunner
{
   public:
    /// The rawlogs of the command line: each `--rawlog` value (a value with * ? or [ is a glob,
    /// its matches sorted; no match is an error), then the lines of `list_file` (when not
    /// empty; blank lines and # comments skipped; relative paths are relative to the list's
    /// folder). Throws naming the pattern or the file.
    static std::vector<std::string> expandRawlogs(const std::vector<std::string>& args,
                                                  const std::string& list_file);
    /// Out folder names: OUT/<stem>, made unique with _2, _3, ... in the given order.
    static std::vector<std::string> outDirs(const std::vector<std::string>& rawlogs,
                                            const std::string& out_dir);

    /// Runs every rawlog (`jobs` at a time) and writes the summary table; returns the rows in
    /// the input order. Throws only for problems common to all runs (config, out folder).
    /// `strict` as in SlamApp::run; a run that read only part of its input has the status
    /// "partial" and its first bad record in the error column. `resume`: a run whose folder
    /// holds the mark of a finished run (OUT/<stem>/batch_row) with the same key (runKey: the
    /// parameters in effect and the rawlog's path, size and modification time) is not redone;
    /// its row is the one it had. Runs that failed, were interrupted or killed are redone.
    std::vector<BatchRow> run(const std::string& config_path,
                              const std::vector<std::string>& rawlogs, const std::string& out_dir,
                              const std::vector<std::string>& overrides, int jobs, bool quiet,
                              bool strict = false, bool resume = false);

    /// One run of a batch (a cluster task): rawlog `index` of `rawlogs` into its folder of the
    /// whole batch (outDirs), leaving its row in OUT/<stem>/batch_row for merge(). Writes no
    /// table. Throws for an index outside the list and for problems common to all runs.
    BatchRow runOne(const std::string& config_path, const std::vector<std::string>& rawlogs,
                    size_t index, const std::string& out_dir,
                    const std::vector<std::string>& overrides, bool quiet, bool strict = false);

    /// The table of a batch whose runs were made by runOne (cluster tasks), from their rows:
    /// runs nothing. A run whose folder has no row of the same key (task killed, cancelled, out
    /// of time, or not started) is "not_run". Writes OUT/batch_summary.csv and .md.
    std::vector<BatchRow> merge(const std::string& config_path,
                                const std::vector<std::string>& rawlogs, const std::string& out_dir,
                                const std::vector<std::string>& overrides, bool quiet,
                                bool strict = false);

    /// Writes OUT/batch_summary.csv and OUT/batch_summary.md.
    static void writeSummary(const std::vector<BatchRow>& rows, const std::string& out_dir);

    /// "ok", "partial", "error" or "not_run".
    static std::string statusOf(const BatchRow& r);
    /// The row's CSV and Markdown table lines (without newline).
    static std::pair<std::string, std::string> rowLines(const BatchRow& r);
    /// A run's identity for --resume (16 hex digits).
    static std::string runKey(const std::string& effective_config, const std::string& rawlog);
    /// The mark a finished run leaves in its folder.
    static constexpr const char* kRowFile = "batch_row";

   private:
    /// Reads OUT/<stem>/batch_row. `finished_only` (--resume): only a run that ended by itself
    /// with outputs (status ok or partial, not stopped by a signal); otherwise any row.
    static bool loadDone(const std::string& dir, const std::string& key, BatchRow& row,
                         bool finished_only);
    static void saveDone(const BatchRow& row, const std::string& key);
    /// Runs rows[i] (its rawlog and out_dir set) and leaves its row file.
    static void runRow(BatchRow& row, const std::string& config_path,
                       const std::vector<std::string>& overrides, const std::string& key,
                       bool strict, RunMonitor* monitor);
    static std::vector<std::string> keysOf(const std::string& config_path,
                                           const std::vector<std::string>& rawlogs,
                                           const std::vector<std::string>& overrides, bool strict);
};

}  // namespace dekf::app
