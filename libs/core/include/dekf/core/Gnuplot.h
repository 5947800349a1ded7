#pragma once
/// \file Gnuplot.h
/// Plots through gnuplot (Debian package gnuplot-nox), run as a separate process.

#include <string>

namespace dekf::core
{
/// True when a `gnuplot` executable is on the PATH.
bool gnuplotAvailable();

/// Runs `script` with gnuplot; throws std::runtime_error with gnuplot's message on failure.
/// The script is kept as `script_path` so that a user can re-run or edit the plot.
void runGnuplot(const std::string& script, const std::string& script_path);

}  // namespace dekf::core
