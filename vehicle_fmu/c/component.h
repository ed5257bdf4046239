/* The FMU instance shared by the FMI 3.0 and FMI 2.0 plumbing: variable access by value
 * reference, the state machine's parameter rules, logging and FMU state (de)serialisation. */
#ifndef RAILCOSIM_COMPONENT_H
#define RAILCOSIM_COMPONENT_H

#include <stdarg.h>
#include <stddef.h>

#include "model.h"

typedef enum { PHASE_INSTANTIATED, PHASE_INITIALIZATION, PHASE_STEP, PHASE_TERMINATED } Phase;

typedef enum { ST_OK = 0, ST_WARNING = 1, ST_ERROR = 3 } Status;

typedef struct Component Component;
typedef void (*GenericCallback)(void); /* any function pointer, cast back by its owner */
typedef void (*LogFunction)(Component *c, Status status, const char *category, const char *message);

struct Component {
    ModelData data; /* the whole model state; everything below is not part of it */
    Phase phase;
    int logging_on;
    char instance_name[256];
    LogFunction log;
    void *env;     /* FMI instance environment */
    void *logger;              /* FMI 2: the callback functions struct */
    GenericCallback callback;  /* FMI 3: the log message callback */
};

void component_init(Component *c, const char *instance_name, LogFunction log, void *env,
                    void *logger, int logging_on);
/* Back to defaults and the instantiated phase (fmiReset), keeping the callbacks. */
void component_reset(Component *c);
void log_error(Component *c, const char *fmt, ...);

Status component_enter_initialization(Component *c);
Status component_exit_initialization(Component *c);
Status component_do_step(Component *c, double t, double h);

/* Float64 access. Scalars and the FMI 3 arrays M, C, K (N_DOF*N_DOF values each). */
Status component_get_float64(Component *c, const unsigned int *vr, size_t nvr, double *values,
                             size_t nvalues);
Status component_set_float64(Component *c, const unsigned int *vr, size_t nvr, const double *values,
                             size_t nvalues);
Status component_get_int32(Component *c, const unsigned int *vr, size_t nvr, int *values);
Status component_set_int32(Component *c, const unsigned int *vr, size_t nvr, const int *values);

/* FMU state: a copy of ModelData. Serialised as a header (magic, version, size) plus the data. */
size_t component_serialized_size(void);
Status component_serialize(const ModelData *state, unsigned char *out, size_t size);
Status component_deserialize(Component *c, const unsigned char *in, size_t size, ModelData *state);

#endif
