#include <dekf/app/ImportApp.h>

int main(int argc, char** argv)
{
    return dekf::app::ImportApp().main(argc, argv);
}
