#include <dekf/app/SlamApp.h>

int main(int argc, char** argv)
{
    return dekf::app::SlamApp().main(argc, argv);
}
