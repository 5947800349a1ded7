#pragma once
/// \file Interrupt.h
/// SIGINT and SIGTERM as a request to stop: the apps finish the frame in hand, write the outputs
/// of the frames done and exit with 128 + the signal's number. A second signal ends the process
/// at once (the signal's default action).

namespace dekf::core
{
/// Installs the handlers (idempotent). Called by the apps' main(), not by the libraries.
void installInterruptHandlers();
/// True once SIGINT or SIGTERM arrived (after installInterruptHandlers()).
bool interruptRequested();
/// The signal that asked to stop (0 when none).
int interruptSignal();
/// "SIGINT", "SIGTERM" or "signal N".
const char* interruptSignalName();

}  // namespace dekf::core
