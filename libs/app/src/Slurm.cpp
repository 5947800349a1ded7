#include <dekf/app/SlamApp.h>
#include <dekf/app/Slurm.h>
#include <dekf/core/Json.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <stdexcept>

namespace dekf::app
{
namespace
{
/// One argument for a POSIX shell: single quotes, a quote as '\''.
std::string shellQuote(const std::string& s)
{
    if (!s.empty() && s.find_first_not_of("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ"
                                          "0123456789_-./=:,+@%") == std::string::npos)
        return s;
    std::string q = "'";
    for (char c : s) q += c == '\'' ? std::string("'\\''") : std::string(1, c);
    return q + "'";
}

std::string commandLine(const std::vector<std::string>& args)
{
    std::string line;
    for (const auto& a : args)
        line += (line.empty() ? "" : " ") +
                (a == "{TASK}" ? "\"$SLURM_ARRAY_TASK_ID\"" : shellQuote(a));
    return line;
}

/// Runs `args` (PATH lookup), returns its exit status; its standard output in `out`, its
/// standard error in `err`.
int runCaptured(const std::vector<std::string>& args, std::string& out, std::string& err)
{
    int po[2], pe[2];
    if (::pipe(po) != 0 || ::pipe(pe) != 0)
        throw std::runtime_error(std::string("cannot run ") + args[0] + ": " +
                                 std::strerror(errno));
    const pid_t pid = ::fork();
    if (pid < 0)
        throw std::runtime_error(std::string("cannot run ") + args[0] + ": " +
                                 std::strerror(errno));
    if (pid == 0)
    {
        ::dup2(po[1], 1);
        ::dup2(pe[1], 2);
        ::close(po[0]);
        ::close(pe[0]);
        std::vector<char*> argv;
        for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
        argv.push_back(nullptr);
        ::execvp(argv[0], argv.data());
        std::fprintf(stderr, "%s", std::strerror(errno));
        ::_exit(127);
    }
    ::close(po[1]);
    ::close(pe[1]);
    // Both pipes are read to their end; sbatch's output is small, so reading one after the
    // other cannot fill the second.
    char b[4096];
    ssize_t n;
    while ((n = ::read(po[0], b, sizeof(b))) > 0) out.append(b, static_cast<size_t>(n));
    while ((n = ::read(pe[0], b, sizeof(b))) > 0) err.append(b, static_cast<size_t>(n));
    ::close(po[0]);
    ::close(pe[0]);
    int status = 0;
    while (::waitpid(pid, &status, 0) < 0 && errno == EINTR)
    {
    }
    return WIFEXITED(status) ? WEXITSTATUS(status)
                             : 128 + (WIFSIGNALED(status) ? WTERMSIG(status) : 0);
}

std::string trimmed(std::string s)
{
    while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ')) s.pop_back();
    return s;
}

std::string sbatch(std::vector<std::string> args, const std::string& what)
{
    std::string out, err;
    const int rc = runCaptured(args, out, err);
    if (rc == 127)
        throw std::runtime_error("cannot run sbatch (" + trimmed(err) +
                                 "): submitting to Slurm needs its client commands on PATH "
                                 "(Debian: slurm-client)");
    if (rc != 0)
        throw std::runtime_error("sbatch failed submitting the " + what + " (exit " +
                                 std::to_string(rc) + "): " + trimmed(err.empty() ? out : err));
    // --parsable: "jobid" or "jobid;cluster".
    std::string id = trimmed(out);
    id = id.substr(0, id.find(';'));
    if (id.empty() || id.find_first_not_of("0123456789") != std::string::npos)
        throw std::runtime_error("sbatch gave no job id for the " + what + ": '" + trimmed(out) +
                                 "'");
    return id;
}

int positive(const core::CommandLine& cl, const std::string& name, int def, int min)
{
    const int64_t v = cl.getInt(name, def);
    if (v < min || v > 1'000'000)
        throw core::CommandLineError("option --" + name + " " + cl.get(name) +
                                     ": must be >= " + std::to_string(min));
    return static_cast<int>(v);
}
}  // namespace

void SlurmOptions::addOptions(core::CommandLine& cl)
{
    cl.addOption("slurm-cpus", "N", "Slurm: CPUs per task (default 1)");
    cl.addOption("slurm-mem", "SIZE", "Slurm: memory per task, as sbatch --mem (e.g. 4G)");
    cl.addOption("slurm-time", "LIMIT", "Slurm: time limit per task, as sbatch --time");
    cl.addOption("slurm-partition", "NAME", "Slurm: partition");
    cl.addOption("slurm-max-parallel", "N", "Slurm: at most N tasks at once (default: no limit)");
    cl.addOption("slurm-arg", "ARG", "Slurm: one more sbatch argument, for both jobs", false, true);
    cl.addFlag("slurm-wait", "Slurm: wait for the merge job; exit with its status");
}

SlurmOptions SlurmOptions::fromCommandLine(const core::CommandLine& cl)
{
    SlurmOptions o;
    o.cpus = positive(cl, "slurm-cpus", 1, 1);
    o.max_parallel = positive(cl, "slurm-max-parallel", 0, 0);
    o.mem = cl.get("slurm-mem");
    o.time = cl.get("slurm-time");
    o.partition = cl.get("slurm-partition");
    o.extra = cl.getAll("slurm-arg");
    o.wait = cl.has("slurm-wait");
    for (const auto& [name, v] : {std::pair<const char*, const std::string&>{"slurm-mem", o.mem},
                                  {"slurm-time", o.time},
                                  {"slurm-partition", o.partition}})
        if (cl.has(name) && v.empty())
            throw core::CommandLineError(std::string("option --") + name + " needs a value");
    return o;
}

int slurmExitStatus(const std::string& program, const SlurmSubmission& sub, bool waited)
{
    if (!waited) return 0;
    if (sub.merge_exit != 0)
        std::fprintf(stderr, "%s: the merge job %s exited with %d (see %s/merge_%s.log)\n",
                     program.c_str(), sub.merge_job.c_str(), sub.merge_exit, sub.folder.c_str(),
                     sub.merge_job.c_str());
    return sub.merge_exit;
}

std::string selfExecutable()
{
    std::error_code ec;
    const auto p = std::filesystem::read_symlink("/proc/self/exe", ec);
    if (ec)
        throw std::runtime_error("cannot find this program's path (/proc/self/exe): " +
                                 ec.message());
    return p.string();
}

SlurmSubmission submitToSlurm(const SlurmOptions& opt, const std::string& job_name, size_t tasks,
                              const std::vector<std::string>& task_command,
                              const std::vector<std::string>& merge_command,
                              const std::string& folder)
{
    if (tasks == 0) throw std::runtime_error("nothing to submit: no task");
    ensureWritableDir(folder);
    SlurmSubmission sub;
    sub.folder = std::filesystem::absolute(folder).lexically_normal().string();
    const std::string cwd = std::filesystem::current_path().string();
    auto script = [&](const std::vector<std::string>& cmd)
    {
        return "#!/bin/sh\n# Written by " + job_name +
               " for Slurm; runs in the folder it was "
               "submitted from.\ncd " +
               shellQuote(cwd) + " || exit 1\nexec " + commandLine(cmd) + "\n";
    };
    core::writeFileAtomic(sub.folder + "/array.sh", script(task_command));
    core::writeFileAtomic(sub.folder + "/merge.sh", script(merge_command));

    std::vector<std::string> common = {"sbatch", "--parsable", "--chdir=" + cwd};
    if (!opt.partition.empty()) common.push_back("--partition=" + opt.partition);
    for (const auto& e : opt.extra) common.push_back(e);

    auto a = common;
    a.push_back("--job-name=" + job_name);
    a.push_back("--array=0-" + std::to_string(tasks - 1) +
                (opt.max_parallel > 0 ? "%" + std::to_string(opt.max_parallel) : ""));
    a.push_back("--cpus-per-task=" + std::to_string(opt.cpus));
    if (!opt.mem.empty()) a.push_back("--mem=" + opt.mem);
    if (!opt.time.empty()) a.push_back("--time=" + opt.time);
    a.push_back("--output=" + sub.folder + "/task_%A_%a.log");
    a.push_back(sub.folder + "/array.sh");
    sub.array_job = sbatch(a, "job array");

    auto m = common;
    m.push_back("--job-name=" + job_name + "-merge");
    m.push_back("--dependency=afterany:" + sub.array_job);
    m.push_back("--kill-on-invalid-dep=yes");
    m.push_back("--cpus-per-task=1");
    m.push_back("--output=" + sub.folder + "/merge_%j.log");
    if (opt.wait) m.push_back("--wait");
    m.push_back(sub.folder + "/merge.sh");
    if (!opt.wait)
    {
        sub.merge_job = sbatch(m, "merge job");
        return sub;
    }
    // --wait: sbatch prints the id at submission and exits with the job's status at its end.
    std::string out, err;
    const int rc = runCaptured(m, out, err);
    std::string id = trimmed(out);
    sub.merge_job = id.substr(0, id.find(';'));
    if (sub.merge_job.empty())
        throw std::runtime_error("sbatch failed submitting the merge job (exit " +
                                 std::to_string(rc) + "): " + trimmed(err));
    sub.merge_exit = rc;
    return sub;
}

}  // namespace dekf::app
