#include <dekf/core/CommandLine.h>

#include <cstdlib>
#include <iostream>
#include <sstream>

namespace dekf::core
{
CommandLine::CommandLine(std::string program, std::string summary)
    : program_(std::move(program)), summary_(std::move(summary))
{
    addFlag("help", "print this help and exit");
}

void CommandLine::addOption(const std::string& name, const std::string& value_name,
                            const std::string& help, bool required, bool repeatable)
{
    order_.push_back(name);
    specs_[name] = Spec{value_name, help, required, repeatable, false};
}

void CommandLine::addFlag(const std::string& name, const std::string& help)
{
    order_.push_back(name);
    specs_[name] = Spec{"", help, false, false, true};
}

bool CommandLine::parse(int argc, const char* const* argv)
{
    for (int i = 1; i < argc; ++i)
    {
        std::string a = argv[i];
        if (a.rfind("--", 0) != 0)
            throw CommandLineError("unexpected argument '" + a + "'\n" + usage());
        a = a.substr(2);
        std::optional<std::string> inline_value;
        if (const auto eq = a.find('='); eq != std::string::npos)
        {
            inline_value = a.substr(eq + 1);
            a = a.substr(0, eq);
        }
        const auto it = specs_.find(a);
        if (it == specs_.end()) throw CommandLineError("unknown option '--" + a + "'\n" + usage());
        const Spec& s = it->second;
        if (s.flag)
        {
            if (inline_value) throw CommandLineError("option --" + a + " takes no value");
            values_[a].push_back("1");
            continue;
        }
        std::string v;
        if (inline_value)
            v = *inline_value;
        else
        {
            if (i + 1 >= argc)
                throw CommandLineError("option --" + a + " needs a value <" + s.value_name + ">");
            v = argv[++i];
        }
        if (!s.repeatable && values_.count(a))
            throw CommandLineError("option --" + a + " given twice");
        values_[a].push_back(v);
    }
    if (has("help"))
    {
        std::cout << usage();
        return false;
    }
    for (const auto& name : order_)
        if (specs_[name].required && !has(name))
            throw CommandLineError("missing required option --" + name + "\n" + usage());
    return true;
}

bool CommandLine::has(const std::string& name) const
{
    return values_.count(name) > 0;
}

std::string CommandLine::get(const std::string& name, const std::string& def) const
{
    const auto it = values_.find(name);
    return it == values_.end() ? def : it->second.back();
}

std::vector<std::string> CommandLine::argumentsOf(const std::vector<std::string>& names) const
{
    std::vector<std::string> out;
    for (const auto& n : names)
    {
        const auto v = values_.find(n);
        if (v == values_.end()) continue;
        if (specs_.count(n) && specs_.at(n).flag)
        {
            out.push_back("--" + n);
            continue;
        }
        for (const auto& x : v->second)
        {
            out.push_back("--" + n);
            out.push_back(x);
        }
    }
    return out;
}

std::vector<std::string> CommandLine::getAll(const std::string& name) const
{
    const auto it = values_.find(name);
    return it == values_.end() ? std::vector<std::string>{} : it->second;
}

int64_t CommandLine::getInt(const std::string& name, int64_t def) const
{
    if (!has(name)) return def;
    const std::string v = get(name);
    char* end = nullptr;
    const long long x = std::strtoll(v.c_str(), &end, 10);
    if (v.empty() || *end != '\0')
        throw CommandLineError("option --" + name + " = '" + v + "' is not an integer");
    return x;
}

std::string CommandLine::usage() const
{
    std::ostringstream o;
    o << "Usage: " << program_;
    for (const auto& n : order_)
    {
        const Spec& s = specs_.at(n);
        if (n == "help") continue;
        std::string item = "--" + n + (s.flag ? "" : " " + s.value_name);
        o << " " << (s.required ? item : "[" + item + "]") << (s.repeatable ? "..." : "");
    }
    o << "\n" << summary_ << "\n\nOptions:\n";
    for (const auto& n : order_)
    {
        const Spec& s = specs_.at(n);
        std::string item = "--" + n + (s.flag ? "" : " " + s.value_name);
        o << "  " << item;
        for (size_t k = item.size(); k < 28; ++k) o << ' ';
        o << " " << s.help << (s.repeatable ? " (repeatable)" : "") << "\n";
    }
    return o.str();
}

std::string errorText(const std::exception& e)
{
    // MRPT wraps a message as "==== MRPT exception ====", the message lines, then "Call stack
    // backtrace:" and the frames (a nested exception repeats the three parts); other MRPT
    // messages append the stack after a blank line. Keep the message lines only.
    std::istringstream in(e.what());
    std::string line, out;
    bool stack = false;
    while (std::getline(in, line))
    {
        if (line.rfind("==== MRPT exception ====", 0) == 0)
        {
            stack = false;
            continue;
        }
        if (line.empty() || line.rfind("Call stack backtrace:", 0) == 0) stack = true;
        if (stack) continue;
        out += (out.empty() ? "" : "\n") + line;
    }
    return out.empty() ? std::string(e.what()) : out;
}

}  // namespace dekf::core
