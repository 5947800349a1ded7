#include <dekf/core/Gnuplot.h>
#include <dekf/core/Json.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <stdexcept>

namespace dekf::core
{
bool gnuplotAvailable()
{
    return std::system("gnuplot --version > /dev/null 2>&1") == 0;
}

void runGnuplot(const std::string& script, const std::string& script_path,
                const std::string& output)
{
    writeFileAtomic(script_path, script);
    // The script that runs writes `output` as a temporary, renamed when gnuplot is done: a
    // kill in between leaves the previous plot, never half of one.
    std::string run = script;
    const std::string quoted = "'" + output + "'";
    const std::string tmp = output + ".tmp";
    const bool staged = !output.empty() && run.find(quoted) != std::string::npos;
    for (size_t p = run.find(quoted); staged && p != std::string::npos;
         p = run.find(quoted, p + tmp.size() + 2))
        run.replace(p, quoted.size(), "'" + tmp + "'");
    const std::string run_path = staged ? script_path + ".run" : script_path;
    if (staged) writeFileAtomic(run_path, run);
    const std::string err = script_path + ".log";
    const std::string cmd = "gnuplot '" + run_path + "' > '" + err + "' 2>&1";
    const int rc = std::system(cmd.c_str());
    if (staged) std::remove(run_path.c_str());
    if (rc != 0)
    {
        if (staged) std::remove(tmp.c_str());
        std::ifstream e(err);
        std::string msg((std::istreambuf_iterator<char>(e)), std::istreambuf_iterator<char>());
        throw std::runtime_error("gnuplot failed on '" + script_path + "': " + msg);
    }
    std::remove(err.c_str());
    if (staged && std::rename(tmp.c_str(), output.c_str()) != 0)
        throw std::runtime_error("cannot rename '" + tmp + "' to '" + output + "'");
}
}  // namespace dekf::core
