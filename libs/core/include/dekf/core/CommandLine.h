#pragma once
/// \file CommandLine.h
/// Minimal command-line parser for the dekf apps: `--name value`, `--name=value`, repeatable
/// options (`--set a.b=c --set ...`) and flags. Errors throw CommandLineError.

#include <map>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

namespace dekf::core
{
class CommandLineError : public std::runtime_error
{
   public:
    using std::runtime_error::runtime_error;
};

class CommandLine
{
   public:
    CommandLine(std::string program, std::string summary);

    /// An option taking a value. `repeatable` options collect every occurrence.
    void addOption(const std::string& name, const std::string& value_name, const std::string& help,
                   bool required = false, bool repeatable = false);
    void addFlag(const std::string& name, const std::string& help);

    /// Parses; returns false when --help was asked (usage already printed to stdout).
    bool parse(int argc, const char* const* argv);

    bool has(const std::string& name) const;
    std::string get(const std::string& name, const std::string& def = "") const;
    std::vector<std::string> getAll(const std::string& name) const;
    /// Integer option; throws naming the option when the value is not an integer.
    int64_t getInt(const std::string& name, int64_t def) const;

    std::string usage() const;

    /// The parsed arguments of the options `names` again, as argv items in that order ("--set",
    /// "a.b=1", "--set", ...; a flag as "--name"), for a command line that runs this program
    /// again (the Slurm job scripts). Options not given are left out.
    std::vector<std::string> argumentsOf(const std::vector<std::string>& names) const;

   private:
    struct Spec
    {
        std::string value_name, help;
        bool required = false, repeatable = false, flag = false;
    };
    std::string program_, summary_;
    std::vector<std::string> order_;
    std::map<std::string, Spec> specs_;
    std::map<std::string, std::vector<std::string>> values_;
};

/// An exception as one clear message for the user: MRPT's banner and call stack are dropped,
/// the message lines kept.
std::string errorText(const std::exception& e);

}  // namespace dekf::core
