#include "json_mini.h"

#include <stdlib.h>
#include <string.h>

typedef struct {
    const char *p;
    jnode_t *pool;
    int used, size;
} jctx_t;

static void ws(jctx_t *c)
{
    while (*c->p == ' ' || *c->p == '\n' || *c->p == '\r' || *c->p == '\t')
        c->p++;
}

static int new_node(jctx_t *c, jtype_t t)
{
    if (c->used >= c->size)
        return -1;
    jnode_t *n = &c->pool[c->used];
    memset(n, 0, sizeof *n);
    n->type = t;
    n->first = n->next = -1;
    return c->used++;
}

static int parse_string(jctx_t *c, const char **s, int *len)
{
    if (*c->p != '"')
        return -1;
    const char *start = ++c->p;
    while (*c->p && *c->p != '"') {
        if (*c->p == '\\' && c->p[1])
            c->p++;
        c->p++;
    }
    if (*c->p != '"')
        return -1;
    *s = start;
    *len = (int)(c->p - start);
    c->p++;
    return 0;
}

static int parse_value(jctx_t *c);

static int parse_container(jctx_t *c, int is_obj)
{
    int node = new_node(c, is_obj ? J_OBJ : J_ARR);
    if (node < 0)
        return -1;
    char close = is_obj ? '}' : ']';
    c->p++;
    ws(c);
    int prev = -1;
    if (*c->p == close) {
        c->p++;
        return node;
    }
    for (;;) {
        const char *key = NULL;
        int klen = 0;
        ws(c);
        if (is_obj) {
            if (parse_string(c, &key, &klen) < 0)
                return -1;
            ws(c);
            if (*c->p++ != ':')
                return -1;
        }
        int child = parse_value(c);
        if (child < 0)
            return -1;
        c->pool[child].key = key;
        c->pool[child].klen = klen;
        if (prev < 0)
            c->pool[node].first = child;
        else
            c->pool[prev].next = child;
        prev = child;
        c->pool[node].len++;
        ws(c);
        if (*c->p == ',') {
            c->p++;
            continue;
        }
        if (*c->p == close) {
            c->p++;
            return node;
        }
        return -1;
    }
}

static int parse_value(jctx_t *c)
{
    ws(c);
    char ch = *c->p;
    if (ch == '{' || ch == '[')
        return parse_container(c, ch == '{');
    if (ch == '"') {
        int n = new_node(c, J_STR);
        if (n < 0 || parse_string(c, &c->pool[n].str, &c->pool[n].len) < 0)
            return -1;
        return n;
    }
    if (!strncmp(c->p, "true", 4) || !strncmp(c->p, "false", 5)) {
        int n = new_node(c, J_BOOL);
        if (n < 0)
            return -1;
        c->pool[n].boolean = (ch == 't');
        c->p += (ch == 't') ? 4 : 5;
        return n;
    }
    if (!strncmp(c->p, "null", 4)) {
        c->p += 4;
        return new_node(c, J_NULL);
    }
    int n = new_node(c, J_NUM);
    if (n < 0)
        return -1;
    const char *start = c->p;
    char *end;
    c->pool[n].num = strtod(start, &end);
    if (end == start)
        return -1;
    int is_int = 1;
    for (const char *q = start; q < end; q++)
        if (*q == '.' || *q == 'e' || *q == 'E')
            is_int = 0;
    c->pool[n].is_int = is_int;
    if (is_int)
        c->pool[n].inum = strtoll(start, NULL, 10);
    else
        c->pool[n].inum = (long long)c->pool[n].num;
    c->p = end;
    return n;
}

int json_parse(const char *text, jnode_t *pool, int pool_size)
{
    jctx_t c = {text, pool, 0, pool_size};
    int root = parse_value(&c);
    if (root < 0)
        return -1;
    ws(&c);
    return *c.p == '\0' ? root : -1;
}

int json_get(const jnode_t *pool, int obj, const char *key)
{
    if (obj < 0 || pool[obj].type != J_OBJ)
        return -1;
    size_t kl = strlen(key);
    for (int i = pool[obj].first; i >= 0; i = pool[i].next)
        if ((size_t)pool[i].klen == kl && !strncmp(pool[i].key, key, kl))
            return i;
    return -1;
}

int json_at(const jnode_t *pool, int arr, int i)
{
    if (arr < 0)
        return -1;
    int k = pool[arr].first;
    while (k >= 0 && i-- > 0)
        k = pool[k].next;
    return k;
}

int json_streq(const jnode_t *pool, int node, const char *s)
{
    if (node < 0 || pool[node].type != J_STR)
        return 0;
    size_t l = strlen(s);
    return (size_t)pool[node].len == l && !strncmp(pool[node].str, s, l);
}
